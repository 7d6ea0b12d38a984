"""``optisim psf-bank``, ``optisim render`` and ``optisim render-sequence``."""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

from ..config import SENSOR_PRESETS
from . import _checks as checks

ORDER = 20

#: ``--set`` keys with these prefixes configure the renderer; all others edit the scene.
CONFIG_PREFIXES = ("camera", "projector", "rig", "render", "sequence")


def _add_optics(p: argparse.ArgumentParser, *, aperture_help: str) -> None:
    p.add_argument("--aperture", default="w", help=aperture_help)
    p.add_argument("--preset", choices=list(SENSOR_PRESETS), default=None,
                   help="camera preset: small, full or a named sensor (default: full on CUDA, small on the CPU; "
                        "PSF banks: full)")
    p.add_argument("--variant", default=None, help="Mitsuba variant: auto (default), cuda, llvm or scalar")
    p.add_argument("--spp", type=checks.integer(1, 2**20), default=None,
                   help="light paths per pixel (render, render-sequence: of the layered renderer's sharp image)")
    p.add_argument("--seed", type=checks.seed, default=0, help="sampler seed, 0 to 2^32-1")
    p.add_argument("--mount", choices=["pupil", "physical"], default="pupil",
                   help="mask in the lens plane (pupil) or behind the lens with its thickness (physical)")
    p.add_argument("--camera", type=Path, default=None,
                   help="camera TOML (e.g. from optisim calibrate psf); --preset and --focus override it")


def _add_scene(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="a scene file, or a built-in name (wall, clutter, box_obstacle, cylinders)")
    _add_optics(p, aperture_help="aperture name or SVG/STL file (default: w)")
    p.add_argument("--focus", type=checks.positive, default=None,
                   help="focus distance Z_f in metres (default 0.5, or the --camera file's)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="edit the scene (objects.box.distance=1.5) or a config section "
                        "(projector.*, rig.*, render.*, camera.*, sequence.*); repeatable")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("psf-bank", help="render PSF banks per aperture and focus distance",
                       description="Render, for each depth, the image of a point on the optical axis through "
                                   "the coded aperture, with diffraction, as unit-sum OpenEXR files plus bank.json "
                                   "and a contact sheet. One aperture and focus: OUT is the bank; several: one "
                                   "bank per pair in OUT/<aperture>_zf<focus>.")
    _add_optics(p, aperture_help="aperture name, SVG/STL file, comma list, or 'all' (default: w)")
    p.add_argument("--focus", default=None, help="focus distance(s) Z_f in metres, comma list (default 0.5)")
    p.add_argument("--depths", default="0.3:2.5:0.1", help="start:stop:step (stop included) or a comma list, metres")
    p.add_argument("--out", required=True, type=Path, help="output directory (absent or empty)")
    p.add_argument("--size", type=checks.integer(3), default=129, help="PSF patch side in pixels, odd (default 129)")
    p.add_argument("--renderer", choices=["wave", "mitsuba"], default="wave",
                   help="wave: scalar Fresnel diffraction of the mask, the PSF every path uses (default); "
                        "mitsuba: light tracing through the coded sensor, ray optics, the geometric check")
    p.add_argument("--no-diffraction", action="store_true", help="geometric optics only")
    p.add_argument("--bandwidth", type=checks.number(0.0, what="nanometres"), default=None,
                   help="FWHM of the source's line around 850 nm, nm (default 2, a VCSEL; an IR LED: 30-40)")
    checks.add_overwrite(p)
    checks.add_allow_large(p)
    p.set_defaults(func=run_psf_bank)

    p = sub.add_parser("render", help="render one frame of a scene lit by the dot projector, with its depth",
                       description="Render one frame; writes OUT (intensity) and OUT's stem + '_depth.exr'.")
    _add_scene(p)
    p.add_argument("--out", required=True, type=Path, help="output .exr file")
    checks.add_overwrite(p, "existing output files")
    checks.add_allow_large(p)
    p.set_defaults(func=run_render)

    p = sub.add_parser("render-sequence", help="render the frames an event sensor integrates over a window",
                       description="Render linear-intensity frames over an accumulation window under camera "
                                   "motion, with no image point moving more than a pixel between frames.")
    _add_scene(p)
    p.add_argument("--motion", default="servo", help="servo, linear, or a motion TOML file (default servo)")
    p.add_argument("--window", type=checks.positive, default=0.05, help="window length in seconds (default 0.05)")
    p.add_argument("--start", type=checks.non_negative, default=0.0, help="window start on the trajectory, seconds")
    p.add_argument("--fixed-rate", type=checks.non_negative, default=0.0,
                   help="render at this rate (Hz) instead of adaptively")
    p.add_argument("--out", required=True, type=Path, help="output directory (absent or empty)")
    checks.add_overwrite(p)
    checks.add_allow_large(p)
    p.set_defaults(func=run_render_sequence)


def _split_sets(sets: list[str]) -> tuple[list[str], dict[str, list[str]]]:
    scene_sets: list[str] = []
    config_sets: dict[str, list[str]] = {k: [] for k in CONFIG_PREFIXES}
    for item in sets:
        head, _, rest = item.partition(".")
        if head in config_sets and rest:
            config_sets[head].append(rest)
        else:
            scene_sets.append(item)
    return scene_sets, config_sets


def _section(cls, overrides: list[str], where: str, base: dict | None = None):
    from ..config import ConfigError, apply_overrides, from_dict

    table = apply_overrides(base or {}, overrides)
    try:
        return from_dict(cls, table, f"{where}.")
    except ConfigError as err:
        if not overrides:
            raise
        raise ConfigError(f"--set {err}") from None


def _load_scene(name: str, sets: list[str]):
    """The scene with its ``--set`` edits; an error names ``--set`` when the file alone is valid,
    and an edit of an object the scene lacks names the objects it has."""
    from ..config import ConfigError, load_toml, parse_override
    from ..render.scene import load_scene
    from ..render.scene.schema import scene_path

    try:
        return load_scene(name, sets)
    except ConfigError as err:
        if not sets:
            raise
        error = err
    path = scene_path(name)
    load_scene(name)  # the file alone: if this fails, the file is at fault and its error says so
    known = load_toml(path).get("objects", {})
    for text in sets:
        key, _ = parse_override(text)
        if key[0] == "objects" and len(key) > 2 and key[1] not in known:
            raise ConfigError(f"--set {text}: the scene has no object {key[1]!r} "
                              f"(objects: {', '.join(known) or 'none'})")
    raise ConfigError(f"--set {str(error).removeprefix(f'{path}: ')}")


def _check_beyond_focal_length(scene, focal_length: float) -> None:
    """Refuse an object reaching inside the focal length: it forms no image (psf-bank refuses such depths)."""
    from ..errors import OptisimError

    for name, obj in scene.all_objects.items():
        near = float(obj.bounds()[0][2])
        if near <= focal_length:
            raise OptisimError(f"object {name!r}: its nearest point is at z = {near:g} m, inside the focal length "
                               f"({focal_length:g} m); place it farther (e.g. --set objects.{name}.distance=0.3)")


def camera_table(args: argparse.Namespace, preset: str) -> dict:
    """The camera's TOML table: ``--camera``'s file (or ``preset``), with ``--preset`` and ``--focus`` on top."""
    from ..config import CameraConfig, from_dict, load_toml

    if args.camera is None:
        return {"preset": preset}
    table = load_toml(args.camera)
    from_dict(CameraConfig, table, f"{args.camera}: ")  # a bad file is named in the error
    if args.preset is not None:
        table = {**table, "preset": args.preset}
        table.pop("sensor", None)
    return table


def _setup(args: argparse.Namespace):
    """Scene, camera, mask, projector, rig, render config and sequence config from arguments."""
    from ..apertures import load_aperture
    from ..config import CameraConfig
    from ..motion import Rig
    from ..render.frame import RenderConfig
    from ..render.projector import ProjectorConfig
    from ..render.sequence import SequenceConfig
    from ..render.variant import choose_variant, default_preset

    scene_sets, sets = _split_sets(args.sets)
    aperture = load_aperture(args.aperture)
    scene = _load_scene(args.scene, scene_sets)
    variant = choose_variant(args.variant)
    table = camera_table(args, args.preset or default_preset(variant))
    focus = [f"lens.focus_distance={args.focus}"] if args.focus is not None else []
    # the mask raster spans the aperture's own frame: that is the lens's mask diameter
    camera = _section(CameraConfig, focus + sets["camera"], "camera", table)
    camera = camera.with_mask_diameter(aperture.frame_diameter_mm * 1e-3)
    _check_beyond_focal_length(scene, camera.lens.focal_length)
    render_table = {"seed": args.seed, "mount": {"mode": args.mount}, "variant": args.variant or "auto"}
    if args.spp is not None:
        render_table["spp"] = render_table["sharp_spp"] = args.spp
    render = _section(RenderConfig, sets["render"], "render", render_table)
    projector = _section(ProjectorConfig, sets["projector"], "projector")
    rig = _section(Rig, sets["rig"], "rig")
    sequence = _section(SequenceConfig, sets["sequence"], "sequence")
    return scene, camera, aperture, projector, rig, render, sequence


def _depth_count(text: str) -> int:
    """How many depths ``--depths`` asks for, counted before any list is built."""
    parts = text.strip().split(":")
    if len(parts) != 3:
        return len([p for p in text.split(",") if p.strip()])
    try:
        start, stop, step = (float(p) for p in parts)
    except ValueError:
        return 0  # parse_depths reports the syntax
    if not all(math.isfinite(v) for v in (start, stop, step)) or step <= 0:
        return 0
    return max(int(math.floor((stop - start) / step + 1e-9)) + 1, 0)


def _check_depth_names(depths) -> None:
    """Finite depths whose bank files (named to the mm) are all distinct."""
    import numpy as np

    from ..errors import OptisimError
    from ..render.psf_bank import _depth_file

    if not all(np.isfinite(depths)):
        raise OptisimError("--depths: every depth must be a finite number of metres")
    named: dict[str, float] = {}
    for depth in depths:
        name = _depth_file(depth)
        if name in named:
            other = named[name]
            what = f"{depth:g} m is given twice" if other == depth else f"{other:g} m and {depth:g} m are closer " \
                   "than 1 mm (bank files are named to the mm)"
            raise OptisimError(f"--depths: {what}; give depths at least 1 mm apart")
        named[name] = depth


def _check_blur(depths, size: int, pairs, ray_optics: bool, allow_large: bool) -> None:
    """Eq. 1's blur disc of the openings' bounding radius, plus a 2 px edge each side, must
    fit a patch within the limits, and (ray optics) this patch. A wave PSF's patch is then
    checked by the light it holds (:func:`~optisim.render.psf_bank.check_patch`)."""
    import numpy as np

    from ..errors import OptisimError
    from ..optics.thin_lens import blur_diameter_px

    for aperture, cam in pairs:
        lens = cam.lens  # the blur disc is set by the openings' bounding radius (the aperture's f-number)
        n = aperture.f_number(lens.focal_length * 1e3)
        blur = blur_diameter_px(np.asarray(depths), lens.focal_length, n, lens.focus_distance, cam.sensor.pixel_pitch)
        worst = int(np.argmax(blur))
        need = int(np.ceil(blur[worst])) + 4
        need += 1 - need % 2
        if need > checks.LIMITS["psf_size"].default and not allow_large:
            raise OptisimError(f"--depths/--focus: the PSF at {depths[worst]:g} m with Z_f = {lens.focus_distance:g} m "
                               f"is {blur[worst]:.3g} px wide, more than the {checks.LIMITS['psf_size'].default:g} px "
                               f"a patch may have without {checks.ALLOW_LARGE}; keep the depths nearer the focus")
        if ray_optics and need > size:
            raise OptisimError(f"--size {size}: the PSF at {depths[worst]:g} m with Z_f = {lens.focus_distance:g} m "
                               f"is {blur[worst]:.0f} px wide and would be cropped; pass --size {need} or more, "
                               "or keep the depths nearer the focus")


def run_psf_bank(args: argparse.Namespace) -> int:
    from ..apertures import BUILTIN_APERTURES, load_aperture
    from ..config import CameraConfig, ConfigError
    from ..errors import OptisimError
    from ..io import atomic_dir, check_output_folder
    from ..progress import progress
    from ..render.psf_bank import bank_name, build_psf_bank, check_depths, check_patch, parse_depths
    from ..render.sensor import MaskMount

    if args.size % 2 == 0:
        raise OptisimError(f"--size {args.size}: must be an odd number of pixels >= 3")
    checks.check_limit("psf_size", args.size, args.allow_large, f"--size {args.size}")
    check_output_folder(args.out, overwrite=args.overwrite)
    names = list(BUILTIN_APERTURES) if args.aperture == "all" else [a for a in args.aperture.split(",") if a]
    if not names:
        raise OptisimError("--aperture: give at least one aperture")
    base = _section(CameraConfig, [], "camera", camera_table(args, args.preset or "full"))
    focuses = [base.lens.focus_distance] if args.focus is None else []
    for text in args.focus.split(",") if args.focus is not None else ():
        try:
            focuses.append(checks.positive(text.strip()))
        except argparse.ArgumentTypeError as err:
            raise OptisimError(f"--focus {err}; expected metres, e.g. 0.5 or 0.25,0.5,0.75") from None
    count = _depth_count(args.depths)
    checks.check_limit("psfs", len(names) * len(focuses) * count, args.allow_large,
                       f"{len(names)} aperture(s) x {len(focuses)} focus distance(s) x {count} depths")
    spp = 64 if args.spp is None else args.spp
    if args.renderer == "mitsuba":
        checks.check_limit("psf_paths", len(names) * len(focuses) * count * args.size**2 * spp, args.allow_large,
                           f"{len(names) * len(focuses) * count} PSFs of {args.size} x {args.size} px at {spp} spp")
    depths = parse_depths(args.depths)
    # a PSF patch costs the same at any pitch: the default preset is the real one, full
    try:
        cameras = [base.with_focus(f) for f in focuses]
    except ConfigError as err:
        raise OptisimError(f"--focus: {err}") from None
    if args.bandwidth is not None:
        if not 0 <= args.bandwidth < 425:
            raise OptisimError(f"--bandwidth {args.bandwidth:g}: must be >= 0 and under 425 nm")
        cameras = [dataclasses.replace(c, bandwidth=args.bandwidth * 1e-9) for c in cameras]
    for cam in cameras:
        check_depths(depths, cam)
    apertures = [load_aperture(name) for name in names]
    # the mask raster spans the aperture's own frame: that is the lens's mask diameter
    pairs = [(a, c.with_mask_diameter(a.frame_diameter_mm * 1e-3)) for a in apertures for c in cameras]
    _check_depth_names(depths)
    wave = args.renderer == "wave" and not args.no_diffraction
    _check_blur(depths, args.size, pairs, ray_optics=not wave, allow_large=args.allow_large)
    if wave:  # the light the wave PSF's patch holds
        for aperture, camera in pairs:
            check_patch(aperture, camera, depths, args.size, MaskMount(mode=args.mount))
    banks = [bank_name(a.name, c.lens.focus_distance) for a, c in pairs]
    if len(set(banks)) < len(banks):
        twice = next(b for b in banks if banks.count(b) > 1)
        raise OptisimError(f"--aperture/--focus: two banks would both be named {twice} (focus distances are "
                           "named to the cm); give distinct apertures and focus distances at least 1 cm apart")
    with progress(total=len(pairs) * len(depths), desc="PSF banks", unit="psf") as bar, \
            atomic_dir(args.out, overwrite=args.overwrite) as out:
        for aperture, camera in pairs:
            bank = out / "bank" if len(pairs) == 1 else out / bank_name(aperture.name, camera.lens.focus_distance)
            bar.set_postfix_str(f"{aperture.name} Z_f={camera.lens.focus_distance:g}")
            build_psf_bank(aperture, camera, depths, bank, size=args.size, spp=spp, seed=args.seed,
                           renderer=args.renderer, diffraction=not args.no_diffraction,
                           mount=MaskMount(mode=args.mount), variant=args.variant, on_depth=lambda: bar.update())
            if len(pairs) == 1:  # OUT is the bank itself
                for item in bank.iterdir():
                    item.rename(out / item.name)
                bank.rmdir()
    print(f"wrote {len(pairs)} PSF bank{'s' if len(pairs) > 1 else ''} to {args.out}")
    return 0


def run_render(args: argparse.Namespace) -> int:
    from ..io import atomic_paths, check_output_file, write_exr
    from ..render.frame import scene_renderer

    depth_path = args.out.with_name(args.out.stem + "_depth.exr")
    check_output_file(args.out, overwrite=args.overwrite, suffix=".exr")
    check_output_file(depth_path, overwrite=args.overwrite)
    scene, camera, aperture, projector, rig, render, _ = _setup(args)
    _check_light_paths(camera, render, 1, args.allow_large)
    renderer = scene_renderer(scene, camera, aperture.raster(render.mask_resolution), projector, render, rig,
                              aperture=aperture)
    image = renderer.render()
    depth = renderer.depth()
    with atomic_paths(args.out, depth_path) as (image_tmp, depth_tmp):  # both files or neither
        write_exr(image_tmp, image, header={"aperture": aperture.name,
                                            "focus_distance_m": str(camera.lens.focus_distance)})
        write_exr(depth_tmp, depth, header={"units": "metres, z-depth, 0 = no return"})
    print(f"wrote {args.out} and {depth_path} ({camera.sensor.width}x{camera.sensor.height}, {renderer.variant})")
    return 0


def _check_light_paths(camera, render, frames: float, allow_large: bool) -> None:
    size = f"{camera.sensor.width} x {camera.sensor.height} px"
    checks.check_limit("light_paths", camera.sensor.width * camera.sensor.height * render.spp * frames, allow_large,
                       f"{size} at {render.spp} spp" + (f" x {frames:.4g} frames" if frames != 1 else ""))


def _adaptive_frame_estimate(displacement, sequence, probes: int = 64) -> float:
    """Frames the adaptive sampler will need: the mean image speed, probed at ``probes``
    times over the window, times the window, over the allowed step (px per frame)."""
    import numpy as np

    h = min(sequence.window / (4 * probes), 1e-4)
    starts = sequence.start + (np.arange(probes) + 0.5) * (sequence.window / probes)
    speed = np.mean([displacement(t, t + h) / h for t in starts])
    return float(speed * sequence.window / sequence.max_displacement)


def run_render_sequence(args: argparse.Namespace) -> int:
    import dataclasses

    from ..config import to_dict
    from ..errors import OptisimError
    from ..io import check_output_folder
    from ..motion import load_motion
    from ..progress import progress
    from ..render.frame import scene_renderer
    from ..render.sequence import SequenceRenderer, write_sequence

    check_output_folder(args.out, overwrite=args.overwrite)
    if args.fixed_rate > 0:
        frames = math.ceil(args.window * args.fixed_rate - 1e-9) + 1
        checks.check_limit("frames", frames, args.allow_large,
                           f"--window {args.window:g} s at --fixed-rate {args.fixed_rate:g} Hz")
    scene, camera, aperture, projector, rig, render, sequence = _setup(args)
    trajectory = load_motion(args.motion)
    cap = sequence.max_frames if not args.allow_large else max(sequence.max_frames, 10**7)
    if not args.allow_large:
        cap = min(cap, int(checks.LIMITS["frames"].default))
    sequence = dataclasses.replace(sequence, window=args.window, start=args.start, fixed_rate=args.fixed_rate,
                                   max_frames=cap)
    renderer = scene_renderer(scene, camera, aperture.raster(render.mask_resolution), projector, render, rig,
                              trajectory, sequence.start, aperture=aperture)
    seq = SequenceRenderer(renderer, trajectory, rig, projector, sequence)
    meta = {"scene": scene.name, "aperture": aperture.name, "camera": to_dict(camera), "motion": to_dict(trajectory),
            "rig": to_dict(rig), "projector": to_dict(projector), "render": to_dict(render),
            "variant": renderer.variant}
    if args.fixed_rate == 0:
        estimate = _adaptive_frame_estimate(seq.motion.displacement, sequence)
        checks.check_limit("frames", estimate, args.allow_large,
                           f"--window {args.window:g} s (estimated from the motion's image speed at "
                           f"{sequence.max_displacement:g} px per frame)")
    _check_light_paths(camera, render, estimate if args.fixed_rate == 0 else frames, args.allow_large)
    try:
        times = seq.times()
    except ValueError as err:  # the adaptive sampler's frame cap
        raise OptisimError(f"--window {args.window:g} s: {err}; shorten the window or pass "
                           f"{checks.ALLOW_LARGE}") from None
    with progress(total=len(times), desc="frames", unit="frame") as bar:
        meta = write_sequence(seq, args.out, times=times, metadata=meta, on_frame=lambda f: bar.update())
    print(f"wrote {meta['frames']} frames over {sequence.window * 1e3:g} ms to {args.out}")
    return 0
