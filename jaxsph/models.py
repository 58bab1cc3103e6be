"""Named models: the ``step.Physics`` options behind each name that the command line, the scenes and the
studies use, and the naming of a ``Physics`` by them.

- The defaults (``step.Physics()``), every scene's model: the continuity source with the extrapolated free
  surface (module ``surface``), the hydrostatic walls (``step.hydrostatic_walls``) with the position flag, the
  density terms relaxed over ``step.DENSITY_TIME`` sqrt(H / g), negative pressures set to 0.
- ``PAPER_METHOD``: the method of the paper (the summation-density source of eq. 14, p = 0 on the surface
  particles, the pressure keeps its tension), solved to CG tolerance ``PAPER_TOL``; ``reproduce`` runs it.
- ``PAPER_SOURCE_AND_SURFACE``: the paper's source and free surface without its tension (CG tolerance
  ``PAPER_TOL``), the model the studies compare the defaults with.
- ``PPE_SOURCES`` (``--ppe-source``), ``SURFACES`` (``--surface``), ``SURFACE_FLAGS`` (``--surface-flag``) and
  ``WALLS`` (``--wall-pressure``): the choices of the PPE source, the free surface, the free-surface flag and the
  wall pressure (``step.Physics.source``, ``relaxation``, ``surface``, ``flag``, ``wall``).
"""

from __future__ import annotations

__all__ = ["PAPER_TOL", "PAPER_METHOD", "PAPER_SOURCE_AND_SURFACE", "PPE_SOURCES", "SURFACES", "SURFACE_FLAGS", "WALLS",
           "describe"]

#: the CG tolerance of the paper's method and of its source and surface: the one their comparisons with the defaults
#: were measured at (their summation-density source is stiff at small steps; ``step.TOL`` is checked for the defaults)
PAPER_TOL = 1e-5
PAPER_METHOD = {"tension": True, "source": "density", "surface": "paper", "wall": "source", "tol": PAPER_TOL}
#: ``--ppe-source`` name -> the ``Physics`` options it sets (the hydrostatic walls need the continuity source:
#: the others come with the wall rows of the paper)
PPE_SOURCES = {
    "paper": {"source": "density", "wall": "source"},
    "mixed": {"source": "mixed", "relaxation": 0.05, "wall": "source"},
    "divergence-free": {"source": "mixed", "relaxation": 0.0, "wall": "source"},
    "continuity": {"source": "continuity"},
}
#: ``--surface`` name -> the ``Physics`` options it sets (the paper's surface with the paper's wall rows)
SURFACES = {
    "paper": {"surface": "paper", "wall": "source"},
    "extrapolated": {"surface": "extrapolated"},
}
#: ``--surface-flag`` name -> the ``Physics`` options it sets (``step.Physics.flag``)
SURFACE_FLAGS = {
    "density": {"flag": "density"},
    "position": {"flag": "position"},
}
#: ``--wall-pressure`` name -> the ``Physics`` options it sets (``step.Physics.wall``)
WALLS = {
    "source": {"wall": "source"},
    "neumann": {"wall": "neumann"},
    "hydrostatic": {"wall": "hydrostatic"},
}
PAPER_SOURCE_AND_SURFACE = {**PPE_SOURCES["paper"], **SURFACES["paper"], "tol": PAPER_TOL}


def _named(table: dict, physics, keys) -> str:
    """The first name in ``table`` whose options ``physics`` has (else its ``keys`` written out)."""
    for name, opts in table.items():
        if all((physics.alpha if k == "relaxation" else getattr(physics, k)) == v for k, v in opts.items()):
            return name
    return ", ".join(f"{k}={getattr(physics, k)}" for k in keys)


def describe(physics) -> dict:
    """The model of a ``step.Physics`` as its flags name it: ``ppe_source``, ``surface``, ``surface_flag``,
    ``tension``, ``wall_pressure``."""
    return {"wall_pressure": physics.wall, "ppe_source": _named(PPE_SOURCES, physics, ("source", "relaxation")),
            "surface": _named(SURFACES, physics, ("surface",)), "surface_flag": physics.flag,
            "tension": physics.tension}
