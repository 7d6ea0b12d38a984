"""Typed configuration: frozen dataclasses loaded from TOML with strict checking.

Every stage describes its settings as a dataclass with a docstring under each field;
:func:`from_dict` builds one from a TOML table, refusing unknown keys, wrong types and
impossible values with a message that starts with the dotted key at fault.

Example:
    >>> cam = CameraConfig.from_dict({"preset": "small", "lens": {"focus_distance": 0.75}})
    >>> cam.sensor.width, cam.lens.focus_distance
    (320, 0.75)
    >>> from_dict(LensConfig, {"focus_distance": 0.01})
    Traceback (most recent call last):
    ...
    optisim.errors.ConfigError: focus_distance: must exceed the focal length (0.016 m), got 0.01
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar

from .errors import ConfigError, OptisimError

T = TypeVar("T")


# ---------------------------------------------------------------------------------
# Generic machinery


def require(condition: bool, key: str, message: str) -> None:
    """Raise :class:`ConfigError` ``"key: message"`` unless ``condition`` holds."""
    if not condition:
        raise ConfigError(f"{key}: {message}")


def from_dict(cls: type[T], data: Any, where: str = "") -> T:
    """Build dataclass ``cls`` from a mapping, checking keys, types and values.

    Args:
        cls: a dataclass type; a class defining its own ``from_dict(data, where)``
            classmethod (for presets) is handed the table instead.
        data: the table, e.g. from :func:`load_toml`.
        where: dotted prefix for error messages (``"camera.lens."``).
    """
    own = cls.__dict__.get("from_dict")
    if isinstance(own, classmethod):
        return cls.from_dict(data, where)  # type: ignore[attr-defined]
    return build(cls, data, where)


def build(cls: type[T], data: Any, where: str = "") -> T:
    """The generic part of :func:`from_dict`, for classes that pre-process their table."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where.rstrip('.') or 'config'}: expected a table, got {_describe(data)}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    for key in data:
        if key not in names:
            raise ConfigError(f"{where}{key}: unknown key (expected one of: {', '.join(names)})")
    kwargs = {key: _coerce(hints[key], value, f"{where}{key}") for key, value in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError as err:
        raise ConfigError(f"{where}{err}") from None


def _describe(value: Any) -> str:
    return f"{type(value).__name__} {value!r}" if not isinstance(value, Mapping) else "a table"


def _coerce(tp: Any, value: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        errors = []
        for option in args:
            if option is type(None):
                continue
            try:
                return _coerce(option, value, key)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(errors[0] if errors else f"{key}: unexpected value {value!r}")
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"{key}: must be one of {', '.join(repr(a) for a in args)}, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {_describe(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {_describe(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {_describe(value)}")
        if not math.isfinite(value):
            raise ConfigError(f"{key}: expected a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {_describe(value)}")
        return value
    if tp is Path:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a path string, got {_describe(value)}")
        return Path(value)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected an array, got {_describe(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key}: expected an array of {len(args)} values, got {len(value)}")
        return tuple(_coerce(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected an array, got {_describe(value)}")
        return [_coerce(args[0], v, f"{key}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key}: expected a table, got {_describe(value)}")
        return {str(k): _coerce(args[1], v, f"{key}.{k}") for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, f"{key}.")
    raise TypeError(f"unsupported config type {tp!r} for {key}")


def pop_tag(data: Any, tag: str, choices: Mapping[str, Any], where: str, what: str) -> tuple[Any, dict]:
    """Split a tagged table (``kind = "servo"``, ``type = "box"``) into its choice and the rest.

    Returns the registry entry for the tag and a copy of the table without it.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where.rstrip('.') or what}: expected a table, got {_describe(data)}")
    table = dict(data)
    value = table.pop(tag, None)
    if value not in choices:
        got = "missing" if value is None else f"got {value!r}"
        raise ConfigError(f"{where}{tag}: must be one of {', '.join(map(repr, choices))} ({got})")
    return choices[value], table


def to_dict(obj: Any) -> Any:
    """Plain TOML/JSON-able form of a config (tuples become lists, paths strings)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, Mapping):
        return {str(k): to_dict(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    return obj


def library_file(name_or_path: str | Path, folder: Path, what: str) -> Path:
    """A file of one of the repository's libraries (``scenes/``, ``dataset/``, ``train/``).

    A bare name (``wall``) means ``folder/wall.toml``; anything with a suffix or a
    directory part, or an existing file, is taken as a path (a folder of the same name
    in the working directory, such as a dataset built there, is not).
    """
    path = Path(name_or_path)
    if path.suffix == ".toml" or len(path.parts) > 1 or path.is_file():
        return path
    builtin = folder / f"{path.name}.toml"
    if builtin.is_file():
        return builtin
    known = ", ".join(sorted(p.stem for p in folder.glob("*.toml"))) or "none found"
    raise OptisimError(f"{what} {str(name_or_path)!r}: not a built-in {what} ({known}) or a .toml file")


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a missing or malformed file is a one-line :class:`OptisimError`."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise OptisimError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise OptisimError(f"{path}: is a directory, expected a TOML file") from None
    except tomllib.TOMLDecodeError as err:
        raise OptisimError(f"{path}: invalid TOML: {err}") from None
    except UnicodeDecodeError:
        raise OptisimError(f"{path}: not a text file") from None


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``"a.b=value"`` into its key path and TOML-parsed value.

    The value is read as a TOML value (``0.5``, ``true``, ``[1, 2]``, ``"s"``); a bare
    word that is not valid TOML is taken as a string, so ``aperture=w`` works.
    """
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise OptisimError(f"--set {text!r}: expected key=value, e.g. camera.lens.focus_distance=0.5 (render) "
                           "or samples=64 (dataset build)")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.split("."), value


def blame_overrides(load: Callable[[list[str]], T], overrides: list[str]) -> T:
    """``load(overrides)``, with an error blamed on the ``--set`` at fault when the file alone is valid.

    A loader's errors name its file; when the file loads without the overrides, the first
    override that makes it fail is named instead (``--set 'epochs=-1': epochs: ...``).
    """
    try:
        return load(overrides)
    except ConfigError as err:
        if not overrides:
            raise
        error = err
    load([])  # the file alone: its own error, naming the file, if it is at fault
    for i, text in enumerate(overrides):
        try:
            load(overrides[: i + 1])
        except ConfigError as err:
            message = str(err)
            head, sep, rest = message.partition(": ")
            if sep and (head.endswith(".toml") or "/" in head):  # drop the file's name: it is not at fault
                message = rest
            raise ConfigError(f"--set {text!r}: {message}") from None
    raise error


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Return a copy of ``data`` with each ``key=value`` override applied (dotted keys)."""
    result = _deep_copy(data)
    for text in overrides:
        path, value = parse_override(text)
        node = result
        for part in path[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise OptisimError(f"--set {text!r}: {part} is not a table")
            node = child
        node[path[-1]] = value
    return result


def _deep_copy(data: Any) -> Any:
    if isinstance(data, Mapping):
        return {k: _deep_copy(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_deep_copy(v) for v in data]
    return data


# ---------------------------------------------------------------------------------
# The camera


@dataclasses.dataclass(frozen=True)
class LensConfig:
    """A thin lens whose aperture stop is the coded mask."""

    focal_length: float = 0.016
    """Focal length f, metres (the paper's 16 mm lens)."""
    mask_diameter: float = 0.009
    """Diameter D of the mask's frame, the 9 mm printed disc, metres. Eq. 1 uses
    N = f / D: every mask's PSF is its frame scaled to the blur diameter s."""
    focus_distance: float = 0.5
    """Focus distance Z_f from the lens, metres; must exceed f (the paper's best: 0.5)."""
    mask_scale: float = 1.0
    """Mounted mask's size over its aperture file's frame, as ``optisim calibrate psf``
    measures it (a print that shrank, a stop off the lens plane): every verb sets the
    mask diameter to the aperture's frame diameter times this."""
    mask_rotation: float = 0.0
    """Rotation of the mounted mask about the optical axis, degrees counter-clockwise as
    the image is shown (row 0 on top), as ``optisim calibrate psf`` measures it."""
    aberration_sigma: float = 0.0
    """Residual blur of the real lens (aberrations, sensor tilt) as a Gaussian of this
    standard deviation on the sensor, metres; ``optisim calibrate psf`` fits it."""

    def __post_init__(self) -> None:
        require(self.focal_length > 0, "focal_length", f"must be positive, got {self.focal_length}")
        require(math.isfinite(self.mask_rotation), "mask_rotation", f"must be finite, got {self.mask_rotation}")
        require(math.isfinite(self.aberration_sigma) and self.aberration_sigma >= 0, "aberration_sigma",
                f"must be zero or positive, got {self.aberration_sigma}")
        require(self.mask_diameter > 0, "mask_diameter", f"must be positive, got {self.mask_diameter}")
        require(self.mask_scale > 0, "mask_scale", f"must be positive, got {self.mask_scale}")
        require(
            self.focus_distance > self.focal_length,
            "focus_distance",
            f"must exceed the focal length ({self.focal_length:g} m), got {self.focus_distance:g}",
        )

    @property
    def f_number(self) -> float:
        """N = f / D of the mask frame."""
        return self.focal_length / self.mask_diameter

    @property
    def sensor_distance(self) -> float:
        """Lens-to-sensor distance v = f Z_f / (Z_f - f) that focuses at Z_f."""
        return self.focal_length * self.focus_distance / (self.focus_distance - self.focal_length)


@dataclasses.dataclass(frozen=True)
class SensorConfig:
    """The pixel array."""

    width: int = 1280
    """Pixels across (an IMX636-class event sensor has 1280)."""
    height: int = 720
    """Pixels down."""
    pixel_pitch: float = 4.86e-6
    """Pixel pitch, metres."""

    def __post_init__(self) -> None:
        require(self.width > 0, "width", f"must be a positive number of pixels, got {self.width}")
        require(self.height > 0, "height", f"must be a positive number of pixels, got {self.height}")
        require(self.pixel_pitch > 0, "pixel_pitch", f"must be positive, got {self.pixel_pitch}")

    @property
    def size(self) -> tuple[float, float]:
        """Active area (width, height) in metres."""
        return self.width * self.pixel_pitch, self.height * self.pixel_pitch


SENSOR_PRESETS: dict[str, SensorConfig] = {
    # The paper's class of sensor at full resolution.
    "full": SensorConfig(1280, 720, 4.86e-6),
    # Same field of view, 4x fewer pixels each way: the CPU default for fast runs.
    "small": SensorConfig(320, 180, 19.44e-6),
    # Named sensors (optisim.events.sensors pairs each with its event-sensor preset):
    # Sony IMX636 (Prophesee Gen4.1), 1280 x 720 at 4.86 um (Finateu et al., ISSCC 2020),
    # in the paper's IDS uEye XCP-E.
    "imx636": SensorConfig(1280, 720, 4.86e-6),
    # iniVation DAVIS346: 346 x 260 at 18.5 um (iniVation DAVIS346 datasheet).
    "davis346": SensorConfig(346, 260, 18.5e-6),
    # iniVation DVXplorer: 640 x 480 at 9 um, Samsung's sensor (Son et al., ISSCC 2017).
    "dvxplorer": SensorConfig(640, 480, 9e-6),
}


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """The coded-aperture event camera: lens, sensor and design wavelength."""

    lens: LensConfig = dataclasses.field(default_factory=LensConfig)
    """The thin lens and its focus."""
    sensor: SensorConfig = dataclasses.field(default_factory=SensorConfig)
    """The pixel array."""
    wavelength: float = 850e-9
    """Centre wavelength of the source, metres (the IR dot projector's 850 nm); sets diffraction."""
    bandwidth: float = 2e-9
    """Full width at half maximum of the source's line, metres (a VCSEL dot projector:
    about 1-3 nm; an 850 nm IR LED: 30-40 nm); PSFs average over it, which smooths
    diffraction fringes. 0: monochromatic."""

    def __post_init__(self) -> None:
        require(0 < self.wavelength < 1e-4, "wavelength", f"must be a wavelength in metres, got {self.wavelength}")
        require(0 <= self.bandwidth < self.wavelength / 2, "bandwidth",
                f"must be >= 0 and under half the wavelength, metres, got {self.bandwidth}")

    @classmethod
    def preset(cls, name: str, **lens: float) -> CameraConfig:
        """A camera with a named sensor preset (``full``, ``small`` or a named sensor) and lens overrides."""
        if name not in SENSOR_PRESETS:
            raise ConfigError(f"preset: unknown camera preset {name!r} (known: {', '.join(SENSOR_PRESETS)})")
        return cls(lens=LensConfig(**lens), sensor=SENSOR_PRESETS[name])

    @classmethod
    def from_dict(cls, data: Any, where: str = "") -> CameraConfig:
        """Like :func:`from_dict`, plus a ``preset`` key whose sensor the table may amend."""
        if not isinstance(data, Mapping):
            return build(cls, data, where)
        table = dict(data)
        preset = table.pop("preset", None)
        if preset is not None:
            if preset not in SENSOR_PRESETS:
                raise ConfigError(
                    f"{where}preset: unknown camera preset {preset!r} (known: {', '.join(SENSOR_PRESETS)})"
                )
            sensor = to_dict(SENSOR_PRESETS[preset])
            overrides = table.get("sensor", {})
            if isinstance(overrides, Mapping):
                sensor.update(overrides)
                table["sensor"] = sensor
        return build(cls, table, where)

    @property
    def focus_distance(self) -> float:
        return self.lens.focus_distance

    @property
    def field_of_view(self) -> tuple[float, float]:
        """Full horizontal and vertical field of view in radians (sensor at v)."""
        v = self.lens.sensor_distance
        w, h = self.sensor.size
        return 2 * math.atan(w / (2 * v)), 2 * math.atan(h / (2 * v))

    def with_focus(self, focus_distance: float) -> CameraConfig:
        return dataclasses.replace(self, lens=dataclasses.replace(self.lens, focus_distance=focus_distance))

    def with_mask_diameter(self, mask_diameter: float) -> CameraConfig:
        """The same camera with another mask frame (an aperture's own frame decides it),
        scaled by the calibrated ``lens.mask_scale``."""
        lens = dataclasses.replace(self.lens, mask_diameter=mask_diameter * self.lens.mask_scale)
        return dataclasses.replace(self, lens=lens)

    def with_preset(self, name: str) -> CameraConfig:
        if name not in SENSOR_PRESETS:
            raise ConfigError(f"preset: unknown camera preset {name!r} (known: {', '.join(SENSOR_PRESETS)})")
        return dataclasses.replace(self, sensor=SENSOR_PRESETS[name])
