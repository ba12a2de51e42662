"""The JSON world file: load, validate, save (format in docs/world-format.md).

``load_world(spec)`` takes ``"replica"``, ``"random:SEED"`` or a path to a JSON world file. The
dict form and its validation are :mod:`hcviz.sim.worldformat` (re-exported here).
Validation errors are :class:`hcviz.errors.WorldFileError` with one line naming the file, the field
path and the problem, e.g. ``office.json: tables[3].height: must be a number > 0, got 'abc'``.
"""

from __future__ import annotations

import json
from pathlib import Path

from hcviz.errors import WorldFileError
from hcviz.io_util import atomic_write_text, dumps_json
from hcviz.sim.world import World, walls_from_rooms
from hcviz.sim.worldformat import FORMAT_NAME, FORMAT_VERSION, world_from_dict, world_to_dict

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "load_world",
    "save_world",
    "walls_from_rooms",
    "world_from_dict",
    "world_to_dict",
]


def load_world(spec: str) -> World:
    """A world from ``"replica"``, ``"random:SEED"`` or a JSON world file path."""
    spec = str(spec)
    if spec == "replica":
        from hcviz.sim.replica import replica_world

        return replica_world()
    if spec.startswith("random:"):
        text = spec.split(":", 1)[1]
        try:
            seed = int(text)
        except ValueError:
            raise WorldFileError(
                f"{spec}: the seed of 'random:SEED' must be an integer, got {text!r}"
            ) from None
        if seed < 0:
            raise WorldFileError(f"{spec}: the seed of 'random:SEED' must be >= 0")
        from hcviz.sim.random_world import random_world

        return random_world(seed)
    path = Path(spec)
    if not path.is_file():
        raise WorldFileError(
            f"{spec}: no such world file (WORLD is 'replica', 'random:SEED' or a JSON world file)"
        )
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise WorldFileError(f"{spec}: not a text file ({exc.reason})") from None
    except json.JSONDecodeError as exc:
        raise WorldFileError(
            f"{spec}: not valid JSON: line {exc.lineno} column {exc.colno}: {exc.msg}"
        ) from None
    except OSError as exc:
        raise WorldFileError(f"{spec}: cannot read ({exc.strerror})") from None
    return world_from_dict(data, source=str(path))


def save_world(world: World, path: str | Path) -> None:
    """Write ``world`` as a JSON world file, atomically."""
    atomic_write_text(Path(path), dumps_json(world_to_dict(world), indent=1) + "\n")
