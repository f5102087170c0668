"""``omnibench convert``: calibrated fisheye/pinhole photos -> ERP images (and validity masks)."""

from __future__ import annotations

from pathlib import Path

from omnibench.cli._style import add_output_options, info, show_progress

ORDER = 60

_DESCRIPTION = """\
Convert real camera photos to equirectangular (ERP) images using a Kalibr camchain calibration.
Each output is H x 2H in the camera's own frame (centre column = optical axis, top row = up),
unless --frame cam0 rotates every camera into cam0's orientation. An ERP pixel is valid when its
ray projects validly under the camera model and lands inside the photo; invalid pixels are black.

One photo:   omnibench convert --calib camchain.yaml --image cam0.png --height 512 --out cam0_erp.png
A whole rig: omnibench convert --calib camchain.yaml --image a.png --cam cam0 --image b.png --cam cam1 \\
                 --height 512 --out erp/ --mask-out erp/
  (with several photos --out/--mask-out/--camera-out are folders, giving <cam>_erp.png /
   <cam>_mask.png / <cam>_camera.json, or templates containing {cam}, e.g. --out 'out/{cam}.png')

--camera-out CAM.json writes the photo's camera model (after any intrinsics rescale to the photo's
size) as the JSON a rendered dataset's native_camera cell holds (Kalibr camchain keys), so real and
synthetic frames share one description.
"""


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "convert", help="convert calibrated fisheye photos (Kalibr camchain) to ERP images",
        description=_DESCRIPTION)
    p.add_argument("--calib", required=True, metavar="CAMCHAIN.yaml", help="Kalibr camchain YAML")
    p.add_argument("--image", required=True, action="append", metavar="IMG",
                   help="input photo (repeat for several cameras)")
    p.add_argument("--cam", action="append", metavar="NAME",
                   help="camchain camera of the matching --image (repeat in the same order); "
                        "default cam0, cam1, ... in order")
    p.add_argument("--height", required=True, type=int, metavar="H", help="ERP height in pixels (width = 2H)")
    p.add_argument("--out", required=True, metavar="ERP.png",
                   help="output ERP PNG (several photos: a folder or a template with {cam})")
    p.add_argument("--mask-out", metavar="MASK.png",
                   help="also write the validity mask, 255 = valid, 0 = invalid (several photos: folder or {cam} template)")
    p.add_argument("--camera-out", metavar="CAM.json",
                   help="also write the photo's camera model (at the photo's size) as the native_camera JSON of "
                        "'render --native' datasets (several photos: folder or {cam} template)")
    p.add_argument("--frame", choices=("cam", "cam0"), default="cam",
                   help="ERP orientation: each camera's own frame (default) or cam0's (rig) orientation")
    p.add_argument("--interp", choices=("bilinear", "nearest"), default="bilinear",
                   help="sampling (bilinear for photos, nearest for label/depth images)")
    add_output_options(p)
    p.set_defaults(func=run)


def _output_path(template: str, cam: str, suffix: str, multi: bool, ext: str = ".png") -> Path:
    if "{cam}" in template:
        return Path(template.replace("{cam}", cam))
    p = Path(template)
    if multi or p.is_dir() or template.endswith(("/", "\\")):
        return p / f"{cam}_{suffix}{ext}"
    return p


def run(args) -> int:
    import cv2
    from tqdm import tqdm

    from omnibench.errors import InputError
    from omnibench.geometry.kalibr import load_camchain
    from omnibench.geometry.erp import check_height
    from omnibench.geometry.resample import camera_to_erp

    check_height(args.height)
    chain = load_camchain(args.calib)
    images = args.image
    cams = args.cam or [f"cam{i}" for i in range(len(images))]
    if len(cams) != len(images):
        raise InputError(f"got {len(images)} --image but {len(cams)} --cam; give one --cam per --image")
    if len(set(cams)) != len(cams):
        raise InputError(f"--cam names repeat: {cams}")
    multi = len(images) > 1
    jobs = []
    for img, cam in zip(images, cams):
        calib = chain[cam]  # raises InputError naming the file and the known cameras
        if not Path(img).is_file():
            raise InputError(f"{img}: image not found")
        out = _output_path(args.out, cam, "erp", multi)
        mask = _output_path(args.mask_out, cam, "mask", multi) if args.mask_out else None
        camera = _output_path(args.camera_out, cam, "camera", multi, ".json") if args.camera_out else None
        jobs.append((Path(img), calib, out, mask, camera))
    outs = [j[2] for j in jobs] + [j[k] for j in jobs for k in (3, 4) if j[k] is not None]
    if len(set(outs)) != len(outs):
        raise InputError(f"output paths collide: {[str(o) for o in outs]}; use a folder or a {{cam}} template")
    _check_outputs(args, jobs, multi)

    for img_path, calib, out, mask, camera in tqdm(jobs, desc="convert", unit="image",
                                           disable=len(jobs) < 2 or not show_progress(args)):
        image = cv2.imread(str(img_path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise InputError(f"{img_path}: cannot read the image (not a format OpenCV decodes)")
        model = calib.model
        h, w = image.shape[:2]
        note = ""
        if (w, h) != (model.width, model.height):
            # a resized photo of the same sensor is fine: rescale the intrinsics; anything else is an error
            if abs(w / h - model.width / model.height) > 1.0 / min(h, model.height):
                raise InputError(f"{img_path}: image is {w}x{h} but {args.calib} {calib.name} is calibrated at "
                                 f"{model.width}x{model.height} (different aspect ratio)")
            model = model.resized(w, h)
            note = f" (intrinsics rescaled from {calib.model.width}x{calib.model.height} to {w}x{h})"
        R_erp_cam = calib.T_cam0_cam[:3, :3] if args.frame == "cam0" else None
        erp_img, valid = camera_to_erp(image, model, args.height, R_erp_cam=R_erp_cam, mode=args.interp)
        for path in (out, mask, camera):
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
        _write(cv2, out, erp_img)
        if mask is not None:
            _write(cv2, mask, valid.astype("uint8") * 255)
        if camera is not None:
            _write_camera(camera, model)
        info(args, f"{calib.name}: {img_path} -> {out} ({2 * args.height}x{args.height}, "
              f"{100.0 * valid.mean():.1f}% valid){note}" + (f", mask {mask}" if mask else "")
             + (f", camera {camera}" if camera else ""))
    return 0


#: Image formats the ERP images and masks are written in (OpenCV encoders, lossless or common).
OUTPUT_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".exr", ".webp")


def _check_outputs(args, jobs, multi: bool) -> None:
    """Before converting anything: no output onto an input (photo, calibration), a known image
    extension, and folders where folders are meant."""
    from omnibench.errors import InputError
    from omnibench.fs.guard import output_file, refuse_overlap

    if multi:
        for flag, value in (("--out", args.out), ("--mask-out", args.mask_out), ("--camera-out", args.camera_out)):
            if value and "{cam}" not in value and Path(value).is_file():
                raise InputError(f"{flag} {value}: is a file, but with {len(jobs)} photos it must be a folder "
                                 f"or a template containing {{cam}}")
    inputs = {"--calib": args.calib, **{f"--image {img}": img for img, *_ in jobs}}
    for img, _calib, out, mask, camera in jobs:
        refuse_overlap({"--out": out, "--mask-out": mask, "--camera-out": camera}, inputs)
        output_file(out, "--out", suffixes=OUTPUT_SUFFIXES)
        if mask is not None:
            output_file(mask, "--mask-out", suffixes=OUTPUT_SUFFIXES)
        if camera is not None:
            output_file(camera, "--camera-out", suffixes=(".json",))


def _write_camera(path: Path, model) -> None:
    """``model`` as a ``native_camera`` cell's JSON (``omnibench.data.schema.native_camera_json``)."""
    from omnibench.data.schema import native_camera_json
    from omnibench.fs.atomic import atomic_write_text

    atomic_write_text(path, native_camera_json(model) + "\n")


def _write(cv2, path: Path, image) -> None:
    from omnibench.errors import InputError

    from omnibench.fs.atomic import atomic_write_bytes

    # encode in memory, then an atomic write: an interrupted run never leaves a truncated image
    ok, buf = cv2.imencode(path.suffix, image)
    if not ok:
        raise InputError(f"{path}: OpenCV cannot encode an image as {path.suffix!r}")
    atomic_write_bytes(path, buf.tobytes())
