"""Scene files: a TOML table of named objects, plus optional seeded layouts.

A scene file has a ``description``, named ``[objects.NAME]`` tables (each with a
``type``), and optionally a ``[clutter]`` or ``[corridor]`` table whose objects are
generated from a seed. Named tables can be edited from the command line
(``--set objects.box.distance=1.5``); the file is validated after the edits, and a
mistake is one line naming the file and the dotted key.

Example:
    >>> scene = load_scene("box_obstacle", ["objects.box.distance=2.0"])
    >>> float(scene.all_objects["box"].bounds()[0][2])      # the box's front face
    2.0
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

import optisim

from ...config import apply_overrides, from_dict, library_file, load_toml
from ...errors import ConfigError, OptisimError
from .layouts import ClutterConfig, CorridorConfig, generate_clutter, generate_corridor
from .objects import SceneObject, object_from_dict

#: The repository's library of scene files; a bare name like "wall" means one of these.
SCENES_DIR = Path(optisim.__file__).resolve().parents[1] / "scenes"
SCENE_KEYS = ("name", "description", "objects", "clutter", "corridor")


@dataclasses.dataclass(frozen=True)
class Scene:
    """A scene: named objects and seeded layouts, in world coordinates (the rig's rest
    pose; x right, y down, z forward, metres)."""

    name: str = "scene"
    """Short name (the file's stem)."""
    description: str = ""
    """What the scene is for."""
    objects: Mapping[str, SceneObject] = dataclasses.field(default_factory=dict)
    """The file's own ``[objects.NAME]`` tables."""
    clutter: ClutterConfig | None = None
    """Random clutter generated from a seed, if any."""
    corridor: CorridorConfig | None = None
    """A corridor of pillars generated from a seed, if any."""

    @classmethod
    def from_dict(cls, data: Any, where: str = "") -> Scene:
        """Build from a scene table (see :func:`scene_from_dict`)."""
        return scene_from_dict(data, where=where)

    @functools.cached_property
    def all_objects(self) -> dict[str, SceneObject]:
        """Everything to render: the named objects, then the generated ones."""
        generated: dict[str, SceneObject] = {}
        if self.clutter is not None:
            generated.update(generate_clutter(self.clutter))
        if self.corridor is not None:
            generated.update(generate_corridor(self.corridor))
        for name in self.objects:
            if name in generated:
                raise ConfigError(f"objects.{name}: the name is taken by a generated object")
        return {**self.objects, **generated}

    def with_seed(self, seed: int) -> Scene:
        """The same scene with its layouts drawn from ``seed`` (named objects unchanged)."""
        return dataclasses.replace(
            self,
            clutter=None if self.clutter is None else dataclasses.replace(self.clutter, seed=seed),
            corridor=None if self.corridor is None else dataclasses.replace(self.corridor, seed=seed),
        )

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box (min corner, max corner) of all objects, metres."""
        if not self.all_objects:
            raise OptisimError(f"scene {self.name!r} has no objects")
        boxes = [obj.bounds() for obj in self.all_objects.values()]
        return np.min([lo for lo, _ in boxes], axis=0), np.max([hi for _, hi in boxes], axis=0)

    def depth_range(self) -> tuple[float, float]:
        """Nearest and farthest depth z of any object's geometry, metres."""
        lo, hi = self.bounds()
        return float(lo[2]), float(hi[2])


def scene_from_dict(table: Any, base_dir: Path | None = None, name: str = "scene", where: str = "") -> Scene:
    """Validate a scene table (as read from TOML) and build the :class:`Scene`.

    Args:
        table: the parsed file.
        base_dir: folder that relative mesh paths are relative to.
        name: the scene's name unless the table has a ``name`` key.
        where: dotted prefix for error messages.

    Raises:
        ConfigError: naming the dotted key at fault (``objects.box.size: ...``).
    """
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where.rstrip('.') or 'scene'}: expected a table")
    for key in table:
        if key not in SCENE_KEYS:
            raise ConfigError(f"{where}{key}: unknown key (expected one of: {', '.join(SCENE_KEYS)})")
    objects = table.get("objects", {})
    if not isinstance(objects, Mapping):
        raise ConfigError(f"{where}objects: expected a table of named objects ([objects.NAME])")
    built = {str(key): object_from_dict(value, f"{where}objects.{key}.", base_dir) for key, value in objects.items()}
    layouts = {key: from_dict(cls, table[key], f"{where}{key}.") for key, cls in
               (("clutter", ClutterConfig), ("corridor", CorridorConfig)) if key in table}
    for key in ("name", "description"):
        if key in table and not isinstance(table[key], str):
            raise ConfigError(f"{where}{key}: expected a string, got {type(table[key]).__name__}")
    scene = Scene(name=table.get("name", name), description=table.get("description", ""), objects=built, **layouts)
    scene.all_objects  # generate the layouts now, so a name clash is reported here
    return scene


def builtin_scenes() -> list[str]:
    """Names of the scene files in the repository's ``scenes/`` folder."""
    return sorted(p.stem for p in SCENES_DIR.glob("*.toml"))


def scene_path(name_or_path: str | Path) -> Path:
    """The file for a built-in scene name or a path to a TOML file."""
    return library_file(name_or_path, SCENES_DIR, "scene")


def load_scene(name_or_path: str | Path, overrides: Sequence[str] = ()) -> Scene:
    """Read a scene file (or a built-in name like "wall"), apply ``--set`` style
    overrides (``"objects.box.distance=1.5"``), validate and build it.

    Raises:
        OptisimError: one line naming the file and, for bad values, the dotted key.
    """
    path = scene_path(name_or_path)
    table = apply_overrides(load_toml(path), list(overrides))
    try:
        return scene_from_dict(table, base_dir=path.parent, name=path.stem)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None
