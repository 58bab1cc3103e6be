"""Run settings in a TOML file: ``jaxsph run case.toml`` and ``jaxsph run SCENE --dump-config``.

The file's keys are the ``jaxsph run`` flags without their leading dashes (``dr``, ``h-ratio`` or
``h_ratio``, ``column = [0.146, 0.292]``, ``tension = false``, ``probe = [[1.61, 0.015]]`` ...) plus
``scene``; flags typed on the command line override the file. Unknown keys and values of the wrong type are
``ValueError`` naming the key.
"""

from __future__ import annotations

import argparse
import tomllib

__all__ = ["settings", "apply_file", "apply_params", "dump", "PARAM_KEYS"]

#: the keys of a parameter file (``jaxsph run --params FILE.json``): the ``run`` settings a fit can set
PARAM_KEYS = ("kernel", "kernel_weight", "h_ratio", "nu", "gate_speed", "cfl")
#: scenes whose gate speed is part of the experiment: a parameter file's ``gate_speed`` (a fitted release) is not
#: applied to them
OWN_GATE = ("cruchaga",)

#: settings that describe how a run reports, not what it computes: not written by ``dump``
NOT_DUMPED = ("out", "quiet", "dump_config", "frames", "movie")


def settings(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    """The ``run`` parser's settings by destination name (the positional ``scene`` included)."""
    return {a.dest: a for a in parser._actions if a.dest != "help"}  # argparse lists its actions only here


def _check(path: str, key: str, value, action: argparse.Action):
    """``value`` of ``key`` converted to what ``action`` stores, or a ``ValueError`` naming the key."""
    def bad(what):
        return ValueError(f"{path}: key {key!r}: expected {what}, got {value!r}")

    if action.nargs == 0:  # a switch (store_true / store_false)
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    number = action.type in (float, int)
    if action.nargs == 2 and isinstance(action, argparse._AppendAction):  # repeatable (--probe X Y)
        if not isinstance(value, list):
            raise bad("a list of pairs of numbers, e.g. [[1.61, 0.015]]")
        return [_pair(path, key, v) for v in value]
    if action.nargs == 2:
        return _pair(path, key, value)
    if number:
        ok = isinstance(value, int) if action.type is int else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok:
            raise bad("a whole number" if action.type is int else "a number")
        return action.type(value)
    if not isinstance(value, str):
        raise bad("a string")
    if action.choices and value not in action.choices:
        raise ValueError(f"{path}: key {key!r}: {value!r} is not one of {', '.join(action.choices)}")
    return value


def _pair(path: str, key: str, value) -> list[float]:
    """``value`` of ``key`` as two floats, or a ``ValueError`` naming the key."""
    if not (isinstance(value, list) and len(value) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        raise ValueError(f"{path}: key {key!r}: expected two numbers, e.g. [0.146, 0.292], got {value!r}")
    return [float(v) for v in value]


def _typed(argv: list[str], actions: dict[str, argparse.Action]) -> set[str]:
    """Destinations of the flags that appear in ``argv``."""
    given = {tok.split("=", 1)[0] for tok in argv if tok.startswith("--")}
    return {dest for dest, a in actions.items() if given & set(a.option_strings)}


def apply_file(args: argparse.Namespace, argv: list[str], parser: argparse.ArgumentParser) -> argparse.Namespace:
    """``args`` of ``jaxsph run FILE.toml ...`` with the file's settings filled in where no flag was typed."""
    path = args.scene
    try:
        with open(path, "rb") as f:
            cfg = tomllib.load(f)
    except OSError as exc:
        raise ValueError(f"scene: cannot read {path!r} ({exc.strerror or exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"scene: {path} is not valid TOML ({exc})") from None
    actions = settings(parser)
    allowed = sorted(d.replace("_", "-") for d in actions if d not in ("dump_config",))
    if "scene" not in cfg:
        raise ValueError(f"{path}: needs a 'scene' key (one of the scene names)")
    typed = _typed(argv, actions)
    for key, value in cfg.items():
        dest = key.replace("-", "_")
        if dest not in actions or dest == "dump_config":
            raise ValueError(f"{path}: unknown key {key!r}; allowed: {', '.join(allowed)}")
        value = _check(path, key, value, actions[dest])
        if dest not in typed:
            setattr(args, dest, value)
    if args.scene.endswith(".toml"):
        raise ValueError(f"{path}: 'scene' must name a scene, not another file")
    return args


def apply_params(args: argparse.Namespace, argv: list[str], parser: argparse.ArgumentParser) -> argparse.Namespace:
    """``args`` of ``jaxsph run SCENE --params FILE.json`` with the file's parameters filled in where no flag was
    typed. The file is a ``jaxsph calibrate`` result (its ``best.params`` and ``kernel``) or an object with keys
    among ``PARAM_KEYS``; anything else is a ``ValueError`` naming ``--params``. A scene of ``OWN_GATE`` keeps its
    measured gate."""
    import json

    path = args.params
    try:
        with open(path) as f:
            data = json.load(f)
    except OSError as exc:
        raise ValueError(f"params: cannot read {path!r} ({exc.strerror or exc})") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"params: {path} is not valid JSON ({exc})") from None
    if isinstance(data, dict) and isinstance(data.get("best"), dict):  # a calibration result
        data = {**({"kernel": data["kernel"]} if "kernel" in data else {}), **data["best"].get("params", {})}
    if not isinstance(data, dict):
        raise ValueError(f"params: {path} must hold a JSON object with keys among {', '.join(PARAM_KEYS)}")
    actions = settings(parser)
    typed = _typed(argv, actions)
    for key, value in data.items():
        if key not in PARAM_KEYS:
            raise ValueError(f"params: {path}: unknown key {key!r}; allowed: {', '.join(PARAM_KEYS)}")
        value = _check(f"params: {path}", key, value, actions[key])
        if key not in typed and not (key == "gate_speed" and args.scene in OWN_GATE):
            setattr(args, key, value)
    return args


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(value)


def dump(values: dict) -> str:
    """A TOML file of ``values`` (``None`` values and reporting settings left out; keys with dashes)."""
    lines = ["# jaxsph run settings: `jaxsph run THIS_FILE`; flags on the command line override them"]
    for dest, value in values.items():
        if value is not None and dest not in NOT_DUMPED:
            lines.append(f"{dest.replace('_', '-')} = {_toml(value)}")
    return "\n".join(lines) + "\n"
