"""Make a synthetic capture with exact ground truth: a textured object on a ChArUco board, filmed by a person.

Writes OUT/capture/ (frames/, board.yaml, camera.json: what a real capture has) and OUT/gt/ (a BOP
dataset root: models, train/000001 = the capture frames with every ground truth, test/000001 = held-out
views with occluders and other lighting, test_targets_bop19.json, synth_info.json). Deterministic for a
seed. See nerfpose.synth.generate for the layout and conventions.
"""

from __future__ import annotations

import argparse

from nerfpose.capture.board import load_board
from nerfpose.errors import InputError
from nerfpose.progress import progress_bar as tqdm
from nerfpose.synth.generate import SynthConfig, make_capture
from nerfpose.synth.objects import KNOWN_OBJECTS
from nerfpose.synth.pbr import MATERIALS


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT (e.g. 640x480), got {text!r}") from None
    return w, h


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", metavar="OUT", help="output folder (replaced atomically when it exists)")
    parser.add_argument("--object", default="blob",
                        help=f"procedural object ({', '.join(KNOWN_OBJECTS)}) or a mesh file (.obj with texture, "
                             ".ply with vertex colours; a folder takes its first mesh). Default: blob")
    parser.add_argument("--mesh-units", default="mm", choices=("mm", "cm", "m"), help="unit of a mesh file (default mm)")
    parser.add_argument("--mesh-up", default="+z", choices=("+x", "-x", "+y", "-y", "+z", "-z"),
                        help="axis of a mesh file that points up when it rests on the board (default +z)")
    parser.add_argument("--material", default=None,
                        choices=MATERIALS,
                        help="pbr: the object's surface (default: the object's own; a mesh file's is plastic)")
    parser.add_argument("--frames", type=int, default=150, help="capture frames (default 150)")
    parser.add_argument("--test-frames", type=int, default=50, help="held-out test views (default 50)")
    parser.add_argument("--trajectory", default="hemisphere", choices=("hemisphere", "turntable", "handheld", "handheld_far"),
                        help="camera path of the capture (default hemisphere; handheld_far: held low and far, "
                             "the whole board in view with small, foreshortened markers)")
    parser.add_argument("--size", type=_size, default=(640, 480), help="image size WxH (default 640x480)")
    parser.add_argument("--board", default=None, help="board.yaml (default: 7x5 ChArUco, 40 mm squares, DICT_6X6_250)")
    parser.add_argument("--occluders", type=int, default=2, help="occluders per test view (default 2)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--distortion", action="store_true",
                        help="lens distortion in the capture frames (k1 -0.12, k2 0.06, small p1 p2)")
    parser.add_argument("--blur", type=float, default=0.0, metavar="PX", help="largest motion blur in px (default 0)")
    parser.add_argument("--noise", type=float, default=1.0, help="sensor noise scale (default 1; 0 = none)")
    parser.add_argument("--no-shadows", action="store_true", help="do not cast shadows")
    parser.add_argument("--renderer", default="basic", choices=("basic", "pbr"),
                        help="basic (ray cast, Lambertian, hard shadows) or pbr (Mitsuba 3 path tracing: area and sky "
                             "light, soft shadows, inter-reflection, glossy and metal materials; pip install "
                             "'nerfpose[pbr]'). Default: basic")
    parser.add_argument("--spp", type=int, default=16, help="pbr: samples per pixel (default 16)")
    parser.add_argument("--pbr-variant", default="auto", choices=("auto", "llvm_ad_rgb", "scalar_rgb"),
                        help="pbr: Mitsuba variant (default auto: llvm_ad_rgb where it runs, else scalar_rgb)")
    parser.add_argument("--threads", type=int, default=1,
                        help="pbr: render threads (default 1; output is byte-identical per seed with 1)")
    parser.add_argument("--flip", action="store_true",
                        help="the object rests on another face (a stable pose, as if dropped: upside down where "
                             "that is stable, else on its side): the second (\"down\") capture of BOP's static "
                             "onboarding; same model frame as the upright capture, board_from_obj in synth_info.json")
    parser.add_argument("--onboarding", default=None, choices=("up", "down", "dynamic"),
                        help="also write the capture (frames, exact masks, cameras, GT) as BOP's model-free "
                             "onboarding sequence onboarding_static/obj_IIIIII_up|down (or onboarding_dynamic/"
                             "obj_IIIIII) under --onboarding-root (nerfpose.datasets.onboarding)")
    parser.add_argument("--obj-id", type=int, default=1, help="object id of the onboarding sequence (default 1)")
    parser.add_argument("--onboarding-root", default=None,
                        help="dataset root of the onboarding sequence (default OUT/gt); an existing sequence "
                             "is refused unless --overwrite")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing onboarding sequence")
    parser.add_argument("--jpeg", type=int, default=0, metavar="QUALITY",
                        help="pass the frames through JPEG at this quality, 1-100 (default 0: off)")


def run(args: argparse.Namespace) -> int:
    board = load_board(args.board) if args.board else None
    w, h = args.size
    cfg = SynthConfig(object=args.object, mesh_units=args.mesh_units, mesh_up=args.mesh_up, material=args.material,
                      frames=args.frames,
                      test_frames=args.test_frames, trajectory=args.trajectory, width=w, height=h, board=board,
                      occluders=args.occluders, seed=args.seed, distortion=bool(args.distortion),
                      blur_px=args.blur, noise=args.noise, shadows=not args.no_shadows, renderer=args.renderer,
                      spp=args.spp, pbr_variant=args.pbr_variant, threads=args.threads, jpeg_quality=args.jpeg,
                      flip=bool(args.flip))
    cfg.check()
    if args.out in ("", "."):
        raise InputError("OUT must be a new or replaceable folder, not the current directory", field="OUT")
    seq = None
    if args.onboarding:
        from pathlib import Path

        from nerfpose.datasets import onboarding

        ob_root = Path(args.onboarding_root) if args.onboarding_root else Path(args.out) / "gt"
        seq = onboarding.sequence_dir(ob_root, args.obj_id, args.onboarding)
        if seq.exists() and not args.overwrite:  # before rendering: nothing half-written
            raise onboarding.OnboardingError("onboarding sequence exists", file=seq,
                                             hint="pass --overwrite to replace it")
    with tqdm(total=cfg.frames + cfg.test_frames, unit="frame", desc="synth") as bar:
        res = make_capture(args.out, cfg, progress=bar.update)
    print(f"wrote {res.root}: {cfg.frames} capture frames, {cfg.test_frames} test views "
          f"({res.info.get('test_targets', 0)} targets with visib_fract >= 0.1)")
    if seq is not None:
        from nerfpose.datasets import onboarding

        onboarding.write_sequence(ob_root, args.obj_id, args.onboarding, res.train_scene, overwrite=True)
        print(f"wrote onboarding sequence {seq}")
    return 0
