"""Scenes: named objects and seeded layouts from TOML, their textures, and their
Mitsuba shapes.

- :mod:`.objects`: plane, box, cylinder, sphere and mesh objects and their geometry;
- :mod:`.texture`: procedural rock-and-moss near-infrared albedo;
- :mod:`.layouts`: seeded clutter and a corridor of pillars;
- :mod:`.schema`: the :class:`Scene` and scene files (:func:`load_scene`);
- :mod:`.shapes`: Mitsuba plugin dicts (:func:`scene_shapes`).

Mitsuba is imported only by :mod:`.shapes`, inside its functions.
"""

from .layouts import ClutterConfig, CorridorConfig, generate_clutter, generate_corridor
from .objects import OBJECT_TYPES, Box, Cylinder, Mesh, Plane, SceneObject, Sphere, object_from_dict
from .schema import SCENES_DIR, Scene, builtin_scenes, load_scene, scene_from_dict, scene_path
from .shapes import object_shapes, object_texture, scene_shapes
from .texture import TextureConfig, texture_image

__all__ = [
    "OBJECT_TYPES", "SCENES_DIR", "Box", "ClutterConfig", "CorridorConfig", "Cylinder", "Mesh", "Plane",
    "Scene", "SceneObject", "Sphere", "TextureConfig", "builtin_scenes", "generate_clutter",
    "generate_corridor", "load_scene", "object_from_dict", "object_shapes", "object_texture",
    "scene_from_dict", "scene_path", "scene_shapes", "texture_image",
]
