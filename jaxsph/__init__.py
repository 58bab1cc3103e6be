"""jaxsph: differentiable incompressible SPH (ISPH) in JAX.

The public API; the code lives in one module per concept (kernels, neighbours, operators, pressure,
surface, step, scenes, models, simulate, sweep, probes, diagnostics, calibrate, plotting, cli).
"""

from . import _xla  # noqa: F401  (XLA:CPU flags; must run before jax creates its backend)
from .diagnostics import DATASETS as DATASETS, compare as compare, errors as errors
from .diagnostics import front as front, height_at as height_at, load_csv as load_csv
from .frames import write_frames as write_frames, write_movie as write_movie
from .kernels import KERNELS as KERNELS, Kernel as Kernel, get_kernel as get_kernel
from .models import PAPER_METHOD as PAPER_METHOD, PAPER_SOURCE_AND_SURFACE as PAPER_SOURCE_AND_SURFACE
from .neighbours import Grid as Grid, Neighbours as Neighbours, build_neighbours as build_neighbours
from .neighbours import make_grid as make_grid
from .operators import density as density, make_pairs as make_pairs
from .operators import pressure_gradient as pressure_gradient, viscous_acceleration as viscous_acceleration
from .particles import DUMMY as DUMMY, FLUID as FLUID, PAD as PAD, WALL as WALL, Particles as Particles
from .pressure import PoissonSystem as PoissonSystem, assemble_ppe as assemble_ppe, solve_ppe as solve_ppe
from .probes import probe_pressure as probe_pressure
from .scenes import SCENES as SCENES, Scene as Scene, buchner as buchner, cruchaga as cruchaga, dam_break as dam_break
from .scenes import get_scene as get_scene, hydrostatic as hydrostatic, koshizuka_oka as koshizuka_oka
from .simulate import Interrupted as Interrupted, Result as Result, SimulationError as SimulationError
from .simulate import rollout as rollout
from .simulate import simulate as simulate
from .step import Params as Params, Physics as Physics, State as State, StepInfo as StepInfo
from .step import make_step as make_step, time_step as time_step, with_coarse as with_coarse
from .sweep import sweep as sweep

__version__ = "0.1.0"
