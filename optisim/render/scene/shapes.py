"""Scene objects as Mitsuba 3 shapes, in world coordinates.

:func:`scene_shapes` returns plugin dicts (and, for meshes, ready-made ``mi.Mesh``
objects) to merge into a ``mi.load_dict({"type": "scene", ...})`` dict. The caller has
chosen the variant (``mi.set_variant``); mono and RGB variants both work, since a
one-channel bitmap reads as grey in RGB. Textures are linear reflectances
(``raw: True``). Mitsuba consumes the tensors it loads, so build fresh shapes for
every ``load_dict``; the texture images themselves are cached.

Every material is a ``twosided`` diffuse BSDF: a plane reflects from either face and a
mesh with inconsistent winding still renders.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from .objects import Box, Cylinder, Mesh, Plane, SceneObject, Sphere
from .schema import Scene
from .texture import TextureConfig, texture_image, texture_shape


@functools.lru_cache(maxsize=64)
def _texture(spec: TextureConfig, extent: tuple[float, float]) -> np.ndarray:
    image = texture_image(spec, texture_shape(spec, extent), extent)
    image.flags.writeable = False
    return image


def object_texture(obj: SceneObject) -> np.ndarray | None:
    """The albedo image mapped onto ``obj`` (None for a constant albedo)."""
    if obj.texture is None:
        return None
    width, height = obj.texture_extent()
    return _texture(obj.texture, (float(width), float(height)))


def _bsdf(obj: SceneObject) -> dict[str, Any]:
    import mitsuba as mi

    image = object_texture(obj)
    if image is None:
        reflectance: Any = obj.reflectance
    else:
        reflectance = {"type": "bitmap", "data": mi.TensorXf(np.ascontiguousarray(image[..., None])), "raw": True}
    return {"type": "twosided", "material": {"type": "diffuse", "reflectance": reflectance}}


def _transform(matrix: np.ndarray) -> Any:
    import mitsuba as mi

    return mi.ScalarTransform4f(np.asarray(matrix, dtype=np.float64).tolist())


def _plane(name: str, obj: Plane) -> dict[str, Any]:
    # Mitsuba's rectangle and cube span [-1, 1] locally: scale by half the size.
    w, h = obj.size
    matrix = obj.pose.matrix @ np.diag([w / 2, h / 2, 1.0, 1.0])
    return {name: {"type": "rectangle", "to_world": _transform(matrix), "bsdf": _bsdf(obj)}}


def _box(name: str, obj: Box) -> dict[str, Any]:
    matrix = obj.pose.matrix @ np.diag([*(np.asarray(obj.size) / 2), 1.0])
    return {name: {"type": "cube", "to_world": _transform(matrix), "bsdf": _bsdf(obj)}}


def _sphere(name: str, obj: Sphere) -> dict[str, Any]:
    return {name: {"type": "sphere", "center": obj.position.tolist(), "radius": obj.radius, "bsdf": _bsdf(obj)}}


def _cylinder(name: str, obj: Cylinder) -> dict[str, Any]:
    half = obj.unit_axis * obj.height / 2
    bottom, top = obj.position - half, obj.position + half
    shapes = {name: {"type": "cylinder", "p0": bottom.tolist(), "p1": top.tolist(), "radius": obj.radius, "bsdf": _bsdf(obj)}}
    # Mitsuba's cylinder is open: close it with disks facing outwards (a disk's normal is its local +z).
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    for cap, centre, turn in ((f"{name}_top", top, np.eye(4)), (f"{name}_bottom", bottom, flip)):
        matrix = np.eye(4)
        matrix[:3, :3] = obj.orientation
        matrix[:3, 3] = centre
        matrix = matrix @ turn @ np.diag([obj.radius, obj.radius, 1.0, 1.0])
        shapes[cap] = {"type": "disk", "to_world": _transform(matrix), "bsdf": _bsdf(obj)}
    return shapes


def _mesh(name: str, obj: Mesh) -> dict[str, Any]:
    import mitsuba as mi

    vertices, faces, uv = obj.arrays()
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(_bsdf(obj))
    mesh = mi.Mesh(name, len(vertices), len(faces), props=props, has_vertex_texcoords=True)
    params = mi.traverse(mesh)
    # The buffer types differ between scalar and JIT variants: build each from its own type.
    for key, array, dtype in (("vertex_positions", vertices, np.float32), ("faces", faces, np.uint32),
                              ("vertex_texcoords", uv, np.float32)):
        params[key] = type(params[key])(np.ascontiguousarray(array, dtype=dtype).ravel())
    params.update()
    return {name: mesh}


_CONVERTERS = {Plane: _plane, Box: _box, Sphere: _sphere, Cylinder: _cylinder, Mesh: _mesh}


def object_shapes(name: str, obj: SceneObject) -> dict[str, Any]:
    """Mitsuba shapes for one object, keyed by shape id (a cylinder has three)."""
    return _CONVERTERS[type(obj)](name, obj)


def scene_shapes(scene: Scene) -> dict[str, Any]:
    """Mitsuba shapes for every object of ``scene``, keyed by shape id (the object's
    name; a cylinder adds ``NAME_top`` and ``NAME_bottom`` caps).

    Example:
        >>> import mitsuba as mi
        >>> _ = mi.set_variant("scalar_rgb")
        >>> from optisim.render.scene import load_scene
        >>> world = mi.load_dict({"type": "scene", **scene_shapes(load_scene("wall"))})
        >>> hit = world.ray_intersect(mi.Ray3f([0, 0, 0], [0, 0, 1]))
        >>> round(float(hit.t), 6)
        1.0
    """
    shapes: dict[str, Any] = {}
    for name, obj in scene.all_objects.items():
        shapes.update(object_shapes(name, obj))
    return shapes
