"""The ``dstdata`` command: a thin shell that parses, calls one library function, prints.

The grammar both commands share is docs/cli.md: ``STORE`` is the first positional argument of
every command that works on a store, ``--domain`` the domain it works on, ``--layer`` the
layer it reads, ``--into`` the domain or layer it writes in the store, ``--out`` a file or
folder it writes outside the store; image sizes are ``WxH``.  Errors from the library
(:class:`dstdata.errors.DstDataError`) are printed as one ``TypeName: message`` line and exit
1; usage errors exit 2; Ctrl-C exits 130 (:func:`dstdata.cli_args.run_command`).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence

from dstdata._version import __version__
from dstdata.cli_args import (
    DEVICES,
    ArgParser,
    Renamed,
    add_scheduler,
    add_size,
    existing_dir,
    existing_file,
    finish_parser,
    finite_float,
    non_negative_float,
    non_negative_int,
    open_interval,
    output_dir,
    output_file,
    output_path,
    percentage,
    positive_float,
    positive_int,
    probability,
    run_command,
    show_progress,
)
from dstdata.errors import UsageError

__all__ = ["build_parser", "main"]

Handler = Callable[[argparse.Namespace], int]

#: the Ctrl-C hint of the commands that write a store (dstdata.cli_args.run_command)
RESUME = "the store keeps what was committed: rerun the same command to resume"
STORE_HELP = "store path or fsspec URL"


def _command(sub: argparse._SubParsersAction, name: str, text: str, *examples: str,
             description: str | None = None, interrupted: str | None = None
             ) -> argparse.ArgumentParser:
    """A subcommand parser with its one-line ``text``, its ``examples`` as the epilog and
    the hint printed after Ctrl-C."""
    p: argparse.ArgumentParser = sub.add_parser(
        name, help=text, description=description or text,
        epilog="example" + ("s" if len(examples) > 1 else "") + ":\n"
        + "\n".join(f"  {e}" for e in examples))
    p.set_defaults(interrupted=interrupted)
    return p


def _progress(args: argparse.Namespace, total: int, desc: str,
              unit: str = "frame") -> Callable[[int], None]:
    """A tqdm progress bar on stderr, as a callback taking the number of items done (none
    with ``--no-progress`` / ``-q``, or when stderr is not a terminal)."""
    from tqdm import tqdm

    bar = tqdm(
        total=total, desc=desc, unit=unit, file=sys.stderr, leave=False,
        disable=None if show_progress(args) else True,
    )  # disable=None: disabled when stderr is not a terminal

    def step(n: int) -> None:
        bar.update(n)
        if bar.n >= total:
            bar.close()

    return step


# -- info ---------------------------------------------------------------------------------
def _add_info(sub: argparse._SubParsersAction) -> None:
    p = _command(sub, "info", "one table of the store's domains", "dstdata info store --json")
    p.add_argument("store", help=STORE_HELP)
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(handler=_cmd_info)


def _cmd_info(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from dstdata.store import open_store
    from dstdata.view.info import format_table, summarize

    store = open_store(args.store)
    rows = summarize(store)
    if args.json:
        print(json.dumps([asdict(r) for r in rows], indent=2))
    else:
        print(format_table(rows))
        pending = store.pending_domains()
        if pending:
            print(f"\nincomplete (being written): {', '.join(pending)}")
    return 0


# -- validate -----------------------------------------------------------------------------
def _add_validate(sub: argparse._SubParsersAction) -> None:
    p = _command(
        sub, "validate",
        "check a store: manifest, schema, intrinsics, depth, neighbours; exit 0 clean, "
        "1 problems, 2 usage",
        "dstdata validate store --deep", "dstdata validate store --domain kitti --geometry")
    p.add_argument("store", help=STORE_HELP)
    p.add_argument("--domain", help="check only this domain (default: every domain)")
    p.add_argument("--deep", action="store_true", help="also recompute content checksums")
    p.add_argument(
        "--geometry",
        action="store_true",
        help="also fit the road plane from depth and K: camera height and pitch against "
        "camera_height_m and the direction of travel (docs/validation.md)",
    )
    p.add_argument("--json", action="store_true", help="print findings as JSON")
    p.set_defaults(handler=_cmd_validate)


def _cmd_validate(args: argparse.Namespace) -> int:
    from dstdata.validate import validate_store

    findings = validate_store(
        args.store, domain=args.domain, deep=args.deep, geometry=args.geometry
    )
    errors = [f for f in findings if f.severity == "error"]
    if args.json:
        print(json.dumps({"ok": not errors, "findings": [f.to_json() for f in findings]}, indent=2))
    else:
        for f in findings:
            print(f)
        warn = sum(f.severity == "warning" for f in findings)
        print(f"{'OK' if not errors else 'FAILED'}: {len(errors)} error(s), {warn} warning(s)")
    return 1 if errors else 0


# -- synth --------------------------------------------------------------------------------
def _add_synth(sub: argparse._SubParsersAction) -> None:
    from dstdata.synth.writers import WRITERS

    p = _command(sub, "synth", "write a synthetic drive in a dataset's native layout",
                 "dstdata synth --format kitti --out data/kitti --frames 20 --size 640x192",
                 interrupted="the output folder is partial: rerun with --overwrite")
    p.add_argument("--format", required=True, choices=sorted(WRITERS),
                   help="the dataset whose on-disk layout is written")
    p.add_argument("--out", required=True, type=output_dir, help="output folder (must be empty)")
    p.add_argument("--frames", type=positive_int, default=20, help="frames per sequence")
    p.add_argument("--sequences", type=positive_int, default=1, help="number of drives")
    p.add_argument("--seed", type=non_negative_int, default=0,
                   help="seed of the world and the drive")
    add_size(p, "image size", default="the dataset's own", example="640x192")
    focal = p.add_mutually_exclusive_group()
    focal.add_argument(
        "--fov-deg", type=open_interval(0, 180, "degrees"),
        help="horizontal field of view in degrees (default: the dataset's own)",
    )
    focal.add_argument("--fx", type=positive_float,
                       help="focal length in pixels (default: the dataset's own)")
    p.add_argument(
        "--camera-height", type=positive_float,
        help="camera height above the road, metres (default: the dataset's own)",
    )
    p.add_argument(
        "--cameras",
        help="comma-separated subset of the rig's cameras (formats with a variable rig, e.g. "
        "ddad: CAMERA_01,CAMERA_05; default: the dataset's rig)",
    )
    p.add_argument("--speed", type=non_negative_float, help="ego speed, m/s (default: the "
                   "rig's, 8 for vkitti2)")
    p.add_argument("--moving", type=non_negative_int,
                   help="moving vehicles per world (default 12)")
    p.add_argument("--oncoming-share", type=probability,
                   help="share of the moving vehicles in the oncoming lanes (default: a round "
                   "robin over the three lanes, 2/3)")
    p.add_argument("--lead-gap", type=positive_float, metavar="M",
                   help="a car ahead in the ego's lane, its rear M metres ahead of the camera "
                   "at the start, at the ego's speed (moves, looks static) plus "
                   "--lead-faster (default: no lead car)")
    p.add_argument("--lead-faster", type=non_negative_float, default=0.0, metavar="M/S",
                   help="the lead car drives this much faster than the ego (pulls away; "
                   "default 0.0)")
    p.add_argument("--truth", action="store_true",
                   help="also write static-scene depth and forward optical flow (vkitti2)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty --out")
    p.set_defaults(handler=_cmd_synth)


def _cmd_synth(args: argparse.Namespace) -> int:
    from dstdata.synth import SynthConfig, synthesize

    config = SynthConfig(
        frames=args.frames,
        sequences=args.sequences,
        seed=args.seed,
        size=args.size,
        fov_deg=args.fov_deg,
        fx=args.fx,
        camera_height_m=args.camera_height,
        cameras=None if args.cameras is None else tuple(args.cameras.split(",")),
        speed_mps=args.speed,
        moving=args.moving,
        oncoming_share=args.oncoming_share,
        lead_gap_m=args.lead_gap,
        lead_faster_mps=args.lead_faster,
        truth=args.truth,
    )
    progress = _progress(args, config.frames * config.sequences, f"synth {args.format}")
    files = synthesize(args.format, args.out, config, overwrite=args.overwrite, progress=progress)
    print(f"wrote {len(files)} files ({args.format}) under {args.out}")
    return 0


# -- ingest -------------------------------------------------------------------------------
def _add_ingest(sub: argparse._SubParsersAction) -> None:
    from dstdata.ingest import ON_ERROR
    from dstdata.sources import SOURCES

    p = _command(sub, "ingest", "read a dataset as it ships and write a native domain",
                 "dstdata ingest kitti data/kitti store --domain kitti",
                 "dstdata ingest ddad data/ddad store --workers 4 --on-error skip",
                 interrupted=RESUME)
    p.add_argument("dataset", choices=sorted(SOURCES), help="the dataset's reader")
    p.add_argument("root", help="the dataset's root folder")
    p.add_argument("store", nargs="?", default=None,
                   help="store path or fsspec URL: an existing store, or an empty or absent "
                   "folder (created)")
    p.add_argument("--store", dest="store_option", action=Renamed, old=("--store",),
                   instead="is now the third positional argument (dstdata ingest DATASET ROOT "
                   "STORE)", help=argparse.SUPPRESS)
    p.add_argument("--domain", help="domain name (default: the dataset name)")
    p.add_argument("--camera", help="the dataset's own camera name (default: its front camera)")
    split = p.add_mutually_exclusive_group()
    split.add_argument("--split", help="a named split of the dataset, or several: A,B "
                       "(default: every frame)")
    split.add_argument(
        "--split-file", type=existing_file,
        help="a split file in the dataset's own syntax (default: none; every frame)",
    )
    p.add_argument(
        "--depth",
        help="which ground truth when the dataset has several (kitti: velodyne | annotated; "
        "waymo: lidar | projection; default: the reader's, docs/sources/)",
    )
    p.add_argument(
        "--lidar-compensation", choices=("none", "ego"),
        help="move each LiDAR return by the ego motion between its capture and the camera "
        "trigger (kitti raw; default ego there, docs/sources/kitti.md; waymo: the TOP laser's "
        "per-pixel poses)",
    )
    p.add_argument(
        "--test-fraction", type=open_interval(0, 1), metavar="F",
        help="vkitti2: the last F of each sequence's frames are split test, the rest train "
        "(the paper: 0.1), whatever --split selects (default: the splits as shipped)",
    )
    p.add_argument(
        "--sweeps", action="store_true",
        help="nuscenes: depth on the camera's non-keyframe images too, from the LiDAR sweep "
        "nearest in time (docs/sources/nuscenes.md)",
    )
    p.add_argument(
        "--hood", choices=("crop", "keep"),
        help="cityscapes: crop (default) the bottom quarter showing the ego car's hood, or keep "
        "it (docs/sources/cityscapes.md)",
    )
    p.add_argument("--workers", type=positive_int, default=1, help="decoding processes")
    add_scheduler(p)
    p.add_argument("--limit", type=positive_int,
                   help="ingest only the first N planned frames (default: all of them)")
    p.add_argument(
        "--on-error",
        choices=ON_ERROR,
        default="raise",
        help="raise: stop at the first bad frame; skip: leave it out and report it",
    )
    p.add_argument("--shard-frames", type=positive_int, default=16, help="frames per shard")
    p.add_argument(
        "--image-codec", choices=("lossless", "source"),
        help="source: keep each image file as the dataset ships it (JPEG/PNG bytes, decoded "
        "on read); lossless: store decoded pixels (default: source for JPEG datasets, "
        "lossless for PNG ones; docs/store-format.md)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing domain")
    p.set_defaults(handler=_cmd_ingest)


def _cmd_ingest(args: argparse.Namespace) -> int:
    from pathlib import Path

    from dstdata.ingest import ingest
    from dstdata.sources import SourceOptions, open_source
    from dstdata.store import create_store

    options = SourceOptions(
        camera=args.camera,
        split=args.split,
        split_file=Path(args.split_file) if args.split_file else None,
        depth=args.depth,
        lidar_compensation=args.lidar_compensation,
        test_fraction=args.test_fraction,
        sweeps=args.sweeps,
        hood=args.hood,
    )
    if (args.store is None) == (args.store_option is None):
        raise UsageError("dstdata ingest: give the store once, as the third argument: "
                         "dstdata ingest DATASET ROOT STORE")
    source = open_source(args.dataset, args.root, options)
    store = create_store(args.store if args.store is not None else args.store_option)
    refs = source.plan()
    planned = len(refs) if args.limit is None else min(args.limit, len(refs))
    res = ingest(
        source,
        store,
        args.dataset if args.domain is None else args.domain,
        workers=args.workers,
        limit=args.limit,
        on_error=args.on_error,
        overwrite=args.overwrite,
        shard_frames=args.shard_frames,
        progress=_progress(args, planned, f"ingest {args.dataset}"),
        refs=refs,
        scheduler=args.scheduler,
        image_codec=args.image_codec,
    )
    if res.unchanged:
        print(
            f"domain {res.domain}: already holds this ingest ({res.frames} frames); nothing to do"
        )
    else:
        print(
            f"domain {res.domain}: {res.frames} frames, {res.written} shards written"
            + (f", {res.resumed} resumed" if res.resumed else "")
        )
    for s in res.skipped:
        print(f"skipped {s['frame']}: {s['error']}: {s['message']}")
    return 0


# -- adjust -------------------------------------------------------------------------------
def _add_adjust(sub: argparse._SubParsersAction) -> None:
    from dstdata.fov import METHODS

    p = _command(
        sub, "adjust",
        "write a derived domain: source frames on a target camera's field of view and canvas",
        "dstdata adjust store --source kitti --target ddad --size 960x608 --into kitti_on_ddad",
        "dstdata adjust store --source kitti --size 640x192 --fx 720 --fy 720 --cx 319.5 "
        "--cy 95.5 --into kitti_640",
        interrupted=RESUME)
    p.add_argument("store", help=STORE_HELP)
    p.add_argument("--source", required=True, help="domain to adjust")
    p.add_argument("--target", help="domain whose camera (median K) defines the canvas "
                   "(default: none; give --fx --fy --cx --cy)")
    add_size(p, "canvas size", default="", example="960x608", required=True,
             reference="the target's frames")
    p.add_argument("--into", "--out", dest="into", required=True, action=Renamed,
                   old=("--out",), metavar="NAME", help="name of the derived domain to write")
    p.add_argument("--method", choices=METHODS, default="fov",
                   help="fov: the paper's field-of-view adjustment; naive-crop / naive-resize: "
                   "its ablations")
    p.add_argument("--split", help="adjust only frames of this split (default: every frame)")
    p.add_argument("--workers", type=positive_int, default=1, help="processes, one shard each")
    add_scheduler(p)
    for name in ("fx", "fy", "cx", "cy"):
        kind = positive_float if name.startswith("f") else finite_float
        p.add_argument(f"--{name}", type=kind,
                       help=f"explicit canvas {name} (px, at --size; default: from --target)")
    p.add_argument(
        "--image-codec", type=_adjust_image_codec, default="lossless", metavar="lossless|jpeg:Q",
        help="lossless: store the adjusted pixels (zstd-1); jpeg:Q: a JPEG of quality Q "
        "(1-100, 4:4:4) per frame",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing domain")
    p.set_defaults(handler=_cmd_adjust)


def _adjust_image_codec(text: str) -> str:
    from dstdata.store.codecs import resolve_image_codec

    try:
        resolve_image_codec(text, allowed=("lossless", "jpeg"))
    except UsageError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def _cmd_adjust(args: argparse.Namespace) -> int:
    from dstdata.adjust import adjust_domain, canvas_from_domain, explicit_canvas
    from dstdata.store import open_store

    width, height = args.size
    store = open_store(args.store)
    explicit = [args.fx, args.fy, args.cx, args.cy]
    if args.target and any(v is not None for v in explicit):
        raise UsageError("give --target or an explicit canvas (--fx --fy --cx --cy), not both")
    if args.target:
        canvas = canvas_from_domain(store.domain(args.target), width, height,
                                    strict_aspect=not args.force_aspect)
    elif all(v is not None for v in explicit):
        canvas = explicit_canvas(args.fx, args.fy, args.cx, args.cy, width, height,
                                 strict_aspect=not args.force_aspect)
    else:
        raise UsageError("the canvas needs --target DOMAIN or all of --fx --fy --cx --cy")
    n = len(store.domain(args.source))
    res = adjust_domain(
        store,
        args.source,
        args.into,
        canvas,
        method=args.method,
        target=args.target,
        split=args.split,
        workers=args.workers,
        overwrite=args.overwrite,
        progress=_progress(args, n, f"adjust {args.source}"),
        scheduler=args.scheduler,
        image_codec=args.image_codec,
    )
    k = res.canvas
    state = "already up to date" if res.unchanged else f"{res.written} shards written"
    print(
        f"domain {res.domain}: {res.frames} frames on canvas {k.width}x{k.height} "
        f"(fx {k.fx:.2f} fy {k.fy:.2f} cx {k.cx:.2f} cy {k.cy:.2f}, "
        f"FOV {k.fov_x_deg:.2f}x{k.fov_y_deg:.2f} deg), {state}"
    )
    return 0


# -- show ---------------------------------------------------------------------------------
def _add_show(sub: argparse._SubParsersAction) -> None:
    p = _command(sub, "show", "save a preview PNG of one frame: RGB, depth, masks",
                 "dstdata show store --domain kitti_on_ddad --index 5 --out preview.png",
                 "dstdata show store --domain kitti --index 5 --layer pred/self --out pred.png")
    p.add_argument("store", help=STORE_HELP)
    p.add_argument("--domain", required=True, help="the domain of the frame")
    p.add_argument("--index", type=non_negative_int, default=0, help="frame index")
    p.add_argument("--out", type=output_file, default="preview.png", help="PNG file to write")
    p.add_argument("--layer", help="draw the RGB and this layer only (pred/…, seg/…, masks/…; "
                   "default: RGB, depth, valid and the masks side by side)")
    p.set_defaults(handler=_cmd_show)


def _cmd_show(args: argparse.Namespace) -> int:
    from dstdata.store import open_store
    from dstdata.view.preview import save_preview

    domain = open_store(args.store).domain(args.domain)
    if args.index >= len(domain):
        raise UsageError(
            f"--index {args.index}: domain {args.domain!r} has {len(domain)} frames "
            f"(0..{len(domain) - 1})"
        )
    panels = save_preview(domain, args.index, args.out, layer=args.layer)
    print(f"wrote {args.out} ({', '.join(panels)})")
    return 0


# -- layers -------------------------------------------------------------------------------
def _layer_option(p: argparse.ArgumentParser, text: str, *, required: bool = True) -> None:
    """``--layer NAME`` (the layer a command reads or acts on; old spelling ``--name``)."""
    p.add_argument("--layer", "--name", dest="layer", required=required, action=Renamed,
                   old=("--name",), metavar="NAME", help=text)


def _add_layers(sub: argparse._SubParsersAction) -> None:
    from dstdata.layers_io import RESIZE

    p = sub.add_parser("layers", help="list, import, export or remove a domain's layers",
                       description="list, import, export or remove a domain's layers")
    lsub = p.add_subparsers(dest="layers_command", required=True, metavar="ACTION")
    ls = _command(lsub, "list", "the committed layers with dtype, producer, report",
                  "dstdata layers list store --domain kitti",
                  "dstdata layers list store --layer masks/motion --json")
    ls.add_argument("store", help=STORE_HELP)
    ls.add_argument("--domain", help="only this domain (default: every domain)")
    _layer_option(ls, "only this layer (default: every layer)", required=False)
    ls.add_argument("--json", action="store_true", help="print JSON (attrs and reports in full)")
    ls.set_defaults(handler=_cmd_layers_list)
    rm = _command(lsub, "remove", "uncommit a layer and delete its files",
                  "dstdata layers remove store --domain kitti --layer pred/mono")
    rm.add_argument("store", help=STORE_HELP)
    rm.add_argument("--domain", required=True, help="the domain of the layer")
    _layer_option(rm, "the layer to remove, e.g. pred/mono")
    rm.set_defaults(handler=_cmd_layers_remove)
    im = _command(lsub, "import", "predictions made elsewhere (.npz or .npy/.png folder)",
                  "dstdata layers import store --domain kitti --into pred/mono --from "
                  "pred.npz", interrupted=RESUME)
    im.add_argument("store", help=STORE_HELP)
    im.add_argument("--domain", required=True, help="the domain the layer belongs to")
    im.add_argument("--into", "--name", dest="into", required=True, action=Renamed,
                    old=("--name",), metavar="NAME",
                    help="the layer to write: pred/NAME, masks/NAME, seg/…")
    im.add_argument(
        "--from",
        dest="source",
        required=True,
        help="FILE.npz keyed by frame_key or index, or a folder of <frame_key>.npy|.png",
    )
    im.add_argument(
        "--scale",
        type=finite_float,
        default=1.0,
        help="multiply values (1/256 for KITTI 16-bit PNG)",
    )
    im.add_argument(
        "--resize",
        choices=RESIZE,
        default="none",
        help="when a plane's size differs from its frame's (default none: an error)",
    )
    im.add_argument("--dtype", help="stored dtype (default float16 pred/, uint8 masks/ …)")
    im.add_argument("--overwrite", action="store_true", help="replace a layer with other content")
    im.set_defaults(handler=_cmd_layers_import)
    ex = _command(lsub, "export", "a layer to .npz, keyed by frame_key, real frame sizes",
                  "dstdata layers export store --domain kitti --layer pred/mono --out "
                  "pred.npz")
    ex.add_argument("store", help=STORE_HELP)
    ex.add_argument("--domain", required=True, help="the domain of the layer")
    _layer_option(ex, "the layer to export, e.g. pred/mono")
    ex.add_argument("--out", required=True, type=output_path, help="FILE.npz to write")
    ex.set_defaults(handler=_cmd_layers_export)


def _cmd_layers_list(args: argparse.Namespace) -> int:
    from dstdata.layers_io import format_layer_rows, layer_rows
    from dstdata.store import open_store

    rows = layer_rows(open_store(args.store), args.domain, args.layer)
    print(json.dumps(rows, indent=2) if args.json else format_layer_rows(rows))
    return 0


def _cmd_layers_remove(args: argparse.Namespace) -> int:
    from dstdata.store import open_store

    open_store(args.store).domain(args.domain).remove_layer(args.layer)
    print(f"removed layer {args.layer} of domain {args.domain}")
    return 0


def _cmd_layers_import(args: argparse.Namespace) -> int:
    import numpy as np

    from dstdata.layers_io import import_layer
    from dstdata.store import open_store

    domain = open_store(args.store).domain(args.domain)
    try:
        dtype = None if args.dtype is None else np.dtype(args.dtype)
    except TypeError:
        raise UsageError(f"--dtype {args.dtype!r}: not a numpy dtype name") from None
    res = import_layer(
        domain,
        args.into,
        args.source,
        scale=args.scale,
        resize=args.resize,
        dtype=dtype,
        overwrite=args.overwrite,
        progress=_progress(args, len(domain), f"import {args.into}"),
    )
    state = "already holds this import; nothing to do" if res.unchanged else "written"
    print(f"layer {args.into} of domain {args.domain}: {res.frames} frames, {state}")
    if res.missing:
        shown = ", ".join(res.missing[:10]) + (" …" if len(res.missing) > 10 else "")
        print(f"{len(res.missing)} frame(s) missing from the input (left 0): {shown}")
    if res.unmatched:
        print(f"{len(res.unmatched)} input key(s) name no frame: {', '.join(res.unmatched[:10])}")
    return 0


def _cmd_layers_export(args: argparse.Namespace) -> int:
    from dstdata.layers_io import export_layer
    from dstdata.store import open_store

    n = export_layer(open_store(args.store).domain(args.domain), args.layer, args.out)
    print(f"wrote {args.out} ({n} frames of {args.layer})")
    return 0


# -- segment ------------------------------------------------------------------------------
def _add_segment(sub: argparse._SubParsersAction) -> None:
    p = _command(
        sub, "segment",
        "layers seg/semantic (trainIds) and seg/instance from an ONNX segmenter card "
        "or the domain's own labels",
        "dstdata segment store --domain ddad --model seg/card.json --instances components",
        "dstdata segment store --domain vkitti2 --from-labels", interrupted=RESUME)
    p.add_argument("store", help=STORE_HELP)
    p.add_argument("--domain", required=True, help="the domain to segment")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--model", metavar="CARD.json", help="semantic segmenter card")
    src.add_argument(
        "--from-labels",
        action="store_true",
        help="copy the domain's exact semantic (and instance) arrays instead of a model",
    )
    inst = p.add_mutually_exclusive_group()
    inst.add_argument("--instance-model", metavar="CARD.json",
                      help="instance segmenter card (default: no seg/instance, unless "
                      "--instances or --from-labels)")
    inst.add_argument(
        "--instances",
        choices=["components"],
        help="components: 8-connected components of each vehicle class (default: none)",
    )
    p.add_argument("--batch", type=positive_int, default=4, help="frames per model run")
    p.add_argument("--device", choices=DEVICES, default="cpu", help="where the model runs")
    p.add_argument(
        "--workers", type=non_negative_int, default=0,
        help="processes, one session each (0: this process)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace layers with other content")
    add_scheduler(p)
    p.set_defaults(handler=_cmd_segment)


def _cmd_segment(args: argparse.Namespace) -> int:
    from dstdata.segment import segment_domain
    from dstdata.store import open_store

    domain = open_store(args.store).domain(args.domain)
    res = segment_domain(
        domain,
        model=args.model,
        from_labels=args.from_labels,
        instance_model=args.instance_model,
        instances=args.instances,
        batch=args.batch,
        device=args.device,
        workers=args.workers,
        overwrite=args.overwrite,
        progress=_progress(args, len(domain), "segment"),
        scheduler=args.scheduler,
    )
    if res.written:
        print(f"domain {args.domain}: wrote {', '.join(res.written)} ({len(domain)} frames)")
    if res.unchanged:
        print(f"domain {args.domain}: {', '.join(res.unchanged)} already hold this; unchanged")
    if res.instances is not None:
        print(f"{res.instances} instance(s) in all")
    return 0


# -- masks --------------------------------------------------------------------------------
def _add_masks(sub: argparse._SubParsersAction) -> None:
    from dstdata.motion import CRITERIA, MaskParams

    d = MaskParams()
    p = _command(
        sub, "masks",
        "local-motion masks (layer masks/motion): vehicles whose self-supervised and "
        "supervised depths disagree after road-median normalisation",
        "dstdata masks store --domain kitti_on_ddad --unsup pred/self --sup pred/sup",
        "dstdata masks store --domain d --unsup pred/self --sup depth --into masks/oracle",
        interrupted=RESUME)
    p.add_argument("store", help=STORE_HELP)
    p.add_argument("--domain", required=True, help="the domain to mask")
    p.add_argument("--unsup", required=True, help="self-supervised depth layer, e.g. pred/self")
    p.add_argument("--sup", required=True, help="supervised depth layer (or array), e.g. pred/sup")
    p.add_argument("--semantic", help="trainId layer (default seg/semantic, else semantic)")
    p.add_argument("--instance", help="instance layer (default seg/instance, else instance)")
    p.add_argument("--C", type=finite_float, default=d.C, help="the cutoff")
    p.add_argument("--R", type=percentage, default=d.R,
                   help="percent of a vehicle's pixels beyond the cutoff that mask it")
    p.add_argument("--criterion", choices=CRITERIA, default=d.criterion,
                   help="how the two depths are compared (docs/motion-masks.md)")
    p.add_argument("--min-road-px", type=non_negative_int, default=d.min_road_px,
                   help="fewer road pixels: no mask, reported")
    p.add_argument("--min-vehicle-px", type=non_negative_int, default=d.min_vehicle_px,
                   help="smaller vehicles are not judged")
    p.add_argument(
        "--dilate", type=non_negative_int, default=d.dilate,
        help="grow the mask by PX pixels",
    )
    p.add_argument("--into", "--out", dest="into", default="masks/motion", action=Renamed,
                   old=("--out",), metavar="LAYER", help="the layer to write")
    p.add_argument("--overwrite", action="store_true", help="replace a layer with other content")
    add_scheduler(p)
    p.set_defaults(handler=_cmd_masks)


def _cmd_masks(args: argparse.Namespace) -> int:
    from dstdata.motion import MaskParams, motion_masks
    from dstdata.store import open_store

    params = MaskParams(
        C=args.C,
        R=args.R,
        criterion=args.criterion,
        min_road_px=args.min_road_px,
        min_vehicle_px=args.min_vehicle_px,
        dilate=args.dilate,
    )
    domain = open_store(args.store).domain(args.domain)
    res = motion_masks(
        domain,
        unsup=args.unsup,
        sup=args.sup,
        semantic=args.semantic,
        instance=args.instance,
        params=params,
        out=args.into,
        overwrite=args.overwrite,
        progress=_progress(args, len(domain), f"masks {args.domain}"),
        scheduler=args.scheduler,
    )
    rep = res.report
    state = "already holds these masks; unchanged" if res.unchanged else "written"
    print(
        f"layer {res.name} of domain {args.domain}: {res.frames} frames, "
        f"{rep.get('flagged_total', 0)} vehicle(s) masked in "
        f"{sum(1 for c in rep.get('flagged_per_frame', []) if c)} frame(s), {state}"
    )
    if rep.get("no_road_count"):
        shown = ", ".join(rep["no_road"][:10]) + (" …" if rep["no_road_count"] > 10 else "")
        print(f"{rep['no_road_count']} frame(s) with fewer than {params.min_road_px} road "
              f"pixels got no mask: {shown}")
    return 0


# -- demo ---------------------------------------------------------------------------------
def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = _command(
        sub, "demo",
        "the main job on the synthetic world: KITTI and DDAD layouts, ingest, "
        "adjust KITTI onto the DDAD camera, validate, summarize",
        "dstdata demo --out demo-store --frames 12 --overwrite",
        interrupted="rerun the same command (with --overwrite to start afresh)")
    p.add_argument("--out", type=output_dir, default="demo-store", help="store to write")
    p.add_argument("--frames", type=positive_int, default=12, help="frames per sequence")
    p.add_argument("--seed", type=non_negative_int, default=0,
                   help="seed of the world and the drives")
    p.add_argument("--overwrite", action="store_true", help="replace an existing demo store")
    p.set_defaults(handler=_cmd_demo)


def _cmd_demo(args: argparse.Namespace) -> int:
    from dstdata.demo import run_demo
    from dstdata.view.info import format_table

    rows, findings, preview = run_demo(
        args.out,
        frames=args.frames,
        seed=args.seed,
        overwrite=args.overwrite,
        progress=_progress(args, 3 * args.frames, "demo: rendering"),
    )
    print(format_table(rows))
    for f in findings:
        print(f)
    errors = sum(f.severity == "error" for f in findings)
    print(
        f"validate: {'OK' if not errors else 'FAILED'} ({errors} error(s)); store at "
        f"{args.out}; preview {preview}"
    )
    return 1 if errors else 0


# -- repair -------------------------------------------------------------------------------
def _add_repair(sub: argparse._SubParsersAction) -> None:
    p = _command(
        sub, "repair",
        "re-derive the frames validate --deep finds damaged, shard by shard, from the "
        "dataset (native) or the source domain (derived)",
        "dstdata repair store --domain kitti --root /data/kitti_raw", interrupted=RESUME)
    p.add_argument("store", help=STORE_HELP)
    p.add_argument("--domain", required=True, help="the domain to repair")
    p.add_argument(
        "--root", type=existing_dir,
        help="the dataset's root, when it moved since the ingest (default: the recorded one)",
    )
    p.set_defaults(handler=_cmd_repair)


def _cmd_repair(args: argparse.Namespace) -> int:
    from dstdata.repair import repair_domain
    from dstdata.store import open_store

    store = open_store(args.store)
    n = len(store.domain(args.domain))
    res = repair_domain(
        store, args.domain, root=args.root, progress=_progress(args, n, f"repair {args.domain}")
    )
    if res.shards:
        print(
            f"domain {res.domain}: re-derived {len(res.frames)} frame(s) in "
            f"{len(res.shards)} shard(s) (frames {res.frames}, shards {res.shards})"
        )
    else:
        print(f"domain {res.domain}: no damaged frames")
    for layer, producer in res.layers.items():
        print(
            f"layer {layer}: damaged; layers are not re-derived: remove it (dstdata layers "
            f"remove {args.store} --domain {res.domain} --layer {layer}) and recompute it with "
            f"its producer ({producer})"
        )
    for f in res.remaining:
        print(f)
    clean = not res.remaining and not res.layers
    print("validate --deep: clean" if clean else f"validate --deep: {len(res.remaining)} error(s)")
    return 0 if clean else 1


# -- lease --------------------------------------------------------------------------------
def _add_lease(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("lease", help="show or break the leases of domain writes in progress",
                       description="show or break the leases of domain writes in progress")
    lsub = p.add_subparsers(dest="lease_command", required=True, metavar="ACTION")
    show = _command(lsub, "show", "every lease: holder host, pid, start, state",
                    "dstdata lease show store")
    show.add_argument("store", help=STORE_HELP)
    show.set_defaults(handler=_cmd_lease_show)
    brk = _command(
        lsub, "break", "remove a stale lease (its writer is gone), so a new writer may start",
        "dstdata lease break store --domain kitti",
        "dstdata lease break store --domain kitti --layer pred/self --force")
    brk.add_argument("store", help=STORE_HELP)
    brk.add_argument("--domain", required=True, help="the domain whose write holds the lease")
    brk.add_argument("--layer", help="the lease of this layer's write (pred/…, seg/…, masks/…; "
                     "default: the domain's own)")
    brk.add_argument(
        "--force", action="store_true", help="also break a lease held from another host"
    )
    brk.set_defaults(handler=_cmd_lease_break)


# -- domains ------------------------------------------------------------------------------
def _add_domains(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("domains", help="list a store's domains, or remove one",
                       description="list a store's domains (committed and unfinished), or "
                       "remove one")
    dsub = p.add_subparsers(dest="domains_command", required=True, metavar="ACTION")
    ls = _command(dsub, "list", "the committed domains and the unfinished writes",
                  "dstdata domains list store")
    ls.add_argument("store", help=STORE_HELP)
    ls.set_defaults(handler=_cmd_domains_list)
    rm = _command(
        dsub, "remove",
        "remove a domain (arrays, table, layers, report) or an unfinished write's staging",
        "dstdata domains remove store kitti_on_ddad",
        "dstdata domains remove store ddad --force",
        description="Remove domain NAME from STORE: uncommit it, then delete its arrays, "
        "table, layers, report and staging; for a write that never committed (interrupted, "
        "or failed on a bad frame), its staging. The lease rules of dstdata lease break: "
        "refused while a live process on this host writes the domain or one of its layers; "
        "a lease from another host needs --force.")
    rm.add_argument("store", help=STORE_HELP)
    rm.add_argument("name", help="the domain to remove")
    rm.add_argument("--force", action="store_true",
                    help="also when a lease from another host holds it (that writer must be "
                    "gone)")
    rm.set_defaults(handler=_cmd_domains_remove)


def _cmd_domains_list(args: argparse.Namespace) -> int:
    from dstdata.store import open_store

    store = open_store(args.store)
    for name in store.domains:
        d = store.domain(name)
        w, h = d.canvas_size
        print(f"{name}: {d.attrs.get('kind', 'native')}, {len(d)} frames, canvas {w}x{h}")
    for name in store.pending_domains():
        if name not in store.domains:
            print(f"{name}: unfinished write (rerun its command to resume, or dstdata domains "
                  f"remove {args.store} {name})")
    if not store.domains and not store.pending_domains():
        print("no domains")
    return 0


def _cmd_domains_remove(args: argparse.Namespace) -> int:
    from dstdata.store import open_store

    store = open_store(args.store)
    committed = args.name in store.domains
    derived = store.remove_domain(args.name, force=args.force)
    what = "domain" if committed else "unfinished write of domain"
    print(f"removed {what} {args.name} from {store.url}")
    if derived:
        print(f"derived from it (kept; repair cannot re-derive them now): {', '.join(derived)}")
    return 0


def _cmd_lease_show(args: argparse.Namespace) -> int:
    from dstdata.store import open_store
    from dstdata.store.lock import lease_state, list_leases

    leases = list_leases(open_store(args.store).location)
    for path, lease in leases:
        print(f"{path}: {lease.what} written by {lease.describe()} [{lease_state(lease)}]")
    if not leases:
        print("no leases: no write in progress")
    return 0


def _cmd_lease_break(args: argparse.Namespace) -> int:
    from dstdata.store import open_store
    from dstdata.store.lock import break_lease, lease_parts

    loc = open_store(args.store).location
    if args.layer is not None:
        from dstdata.store.layers import check_layer_name

        check_layer_name(args.layer)
    what = f"domain {args.domain!r}" + (f" layer {args.layer!r}" if args.layer else "")
    lease = break_lease(loc, lease_parts(args.domain, args.layer), what=what, force=args.force)
    if lease is None:
        print(f"no lease on {what}: nothing to break")
    else:
        print(f"broke the lease on {what} ({lease.describe()}); rerun its command to resume")
    return 0


# -- serve --------------------------------------------------------------------------------
def _add_serve(sub: argparse._SubParsersAction) -> None:
    p = _command(
        sub, "serve",
        "browse a store in a web browser: domains, frame grid, overlays (read-only)",
        "dstdata serve store --port 8000   (then open http://127.0.0.1:8000/)",
        description="Serve a local web page to browse STORE: its domains and intrinsics, a "
        "frame grid, and per frame the RGB with depth, valid, masks, segmentation and "
        "prediction layers as overlays and LiDAR depth as points. Read-only.",
    )
    p.add_argument("store", help=STORE_HELP)
    p.add_argument("--port", type=non_negative_int, default=8000,
                   help="TCP port to listen on; 0 picks a free one (default: %(default)s)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind; anything but loopback exposes the store to the "
                   "network (default: %(default)s)")
    p.set_defaults(handler=_cmd_serve)


def _cmd_serve(args: argparse.Namespace) -> int:
    from dstdata.view.serve import make_server

    server = make_server(args.store, host=args.host, port=args.port)
    print(f"serving {server.browser.store.url} at {server.url} (Ctrl-C stops)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        print(f"interrupted: stopped serving {server.browser.store.url}", file=sys.stderr)
        return 130
    finally:
        server.server_close()
    return 0


COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_adjust,
    _add_demo,
    _add_domains,
    _add_info,
    _add_ingest,
    _add_layers,
    _add_lease,
    _add_masks,
    _add_repair,
    _add_segment,
    _add_serve,
    _add_show,
    _add_validate,
    _add_synth,
]


def build_parser() -> argparse.ArgumentParser:
    """The ``dstdata`` parser: one subcommand per :data:`COMMANDS` entry, the shared
    options (``-v``/``-q``/``--no-progress``) on each (:func:`dstdata.cli_args.finish_parser`)."""
    parser = ArgParser(prog="dstdata", description=__doc__.splitlines()[0],
                       epilog="the grammar of both commands: docs/cli.md")
    parser.add_argument("--version", action="version", version=f"dstdata {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    return finish_parser(parser)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one subcommand; returns the exit status (0 ok, 1 a project error, 2 a usage
    error, 130 Ctrl-C), each failure one line on stderr."""
    return run_command(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
