"""The board method (``labeling/board/``) on synthetic captures of both renderers, beside the masks an
earlier version left; prints (and with --record writes) one row per capture and method.

Captures are made once with ``nerfpose synth`` (cached under --work; PBR ones are slow) and reused:

* ``basic/<object>_s<seed>``: the project's renderer (``--renderer basic``), tuning data;
* ``pbr/<name>``: PBR (``--renderer pbr``); which of them is tuning and which held-out is given by
  --tuning / --heldout (names of folders under ``<work>/pbr``); a held-out capture is only measured
  with --heldout-run, so that no setting is chosen by it by accident.

Methods (--methods): the one named by --as (default ``new``) is the code as it is now, run again
unless --reuse and stored as ``labels_<name>.npz``; any other name is graded from the masks an
earlier run stored under that name (e.g. ``--as before`` at an earlier commit, then
``--methods before,new``; ``old``: the masks of the removed ``labeling/board_method.py``).

Per row: frames, IoU with GT ``mask_visib`` (median / 5th percentile / minimum), the share of frames
labelled (a non-empty mask and no ``hull_off_board`` / ``empty`` flag), the share of frames whose box
is within 2 px (largest edge difference of the BOP box), and seconds per frame (wall, with the load
average of the run beside it, and CPU seconds per frame).

    python benchmarks/label_compare.py [--work /work/scratch/label3] [--basic blob,box,cylinder,thin,dark]
        [--frames 24] [--tuning NAME,...] [--heldout NAME,...] [--heldout-run] [--methods before,new]
        [--as new] [--reuse] [--record] [--section TITLE] [--note TEXT]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")

BAD_FLAGS = ("hull_off_board", "empty")
#: PBR captures under WORK/pbr (16 frames; 640x480 unless named _720 = 1280x720): tuning (``tune_*``: built-in
#: objects, 8 spp, seed 1; ``*_s0``: 4 spp, session 25's, the last four first used as held-out, tuned on since;
#: ``ho_*``: LM-O's own scanned models, 8 spp, session 27's held-out, diagnosed and tuned on in session 28) and
#: held-out (``h3_*``: session 28's, 8 spp, never tuned on: LM-O's holepuncher (dark) at 640x480 and 1280x720,
#: its cat in ``--material glaze`` (glossy), the built-in bowl (thin-walled, never used before), its ape at 1280x720).
TUNING = ("tune_dark_s1", "tune_box_s1", "tune_cup_s1", "tune_thin_s1", "blob_s0", "cylinder_s0", "dark_s0",
          "fuze_s0", "banana_s0", "scissors_s0", "ho_driller_s2", "ho_duck_s2", "ho_can_s2", "ho_eggbox_s2",
          "ho_driller_s3_720", "ho_glue_s3_720")
HELDOUT = ("h3_holepuncher_s4", "h3_cat_glaze_s4", "h3_bowl_s4", "h3_ape_s4_720", "h3_holepuncher_s5_720")


def basic_capture(work: Path, obj: str, seed: int, frames: int) -> Path:
    """The project-renderer capture of ``obj`` (640x480, made once under ``work/basic``)."""
    from nerfpose.synth.generate import SynthConfig, make_capture

    cap = work / "basic" / f"{obj}_s{seed}_f{frames}"
    if not (cap / "gt" / "train" / "000001" / "scene_camera.json").is_file():
        make_capture(cap, SynthConfig(object=obj, frames=frames, test_frames=0, seed=seed))
    return cap


def run_method(cap: Path, method: str, fresh: bool, current: str = "new") -> tuple[dict, dict, float, float]:
    """``method`` on the capture's train scene: the code as it is (``method == current``, run again when
    ``fresh``) or the masks stored under that name: masks {im_id: (H, W) bool}, flags, wall and CPU
    seconds per frame (nan when the masks were reused)."""
    from nerfpose.capture.board import load_board
    from nerfpose.datasets.bop_io import load_scene_camera
    from nerfpose.labeling.scene import load_scene

    store = cap / f"labels_{method}.npz"
    if store.is_file() and (not fresh or method != current):
        z = np.load(store, allow_pickle=True)
        masks = {int(k[1:]): z[k] for k in z.files if k.startswith("m")}
        return masks, z["flags"].item(), float("nan"), float("nan")
    if method != current:
        raise SystemExit(f"{store}: no stored masks of method {method!r} (only --as {current!r} runs the "
                         "code as it is; other names grade the masks an earlier run stored)")
    sd = cap / "gt" / "train" / "000001"
    scene, cams, spec = load_scene(sd), load_scene_camera(sd / "scene_camera.json"), load_board(cap / "capture" / "board.yaml")
    ids = scene.im_ids
    from nerfpose.labeling.board import BoardConfig, label_board

    t0, c0 = time.perf_counter(), time.process_time()
    res = label_board(scene.rgb, ids, {i: cams[i].K for i in ids}, {i: cams[i].cam_from_world for i in ids}, spec,
                      scene.width, scene.height, BoardConfig())
    dt, cpu = (time.perf_counter() - t0) / len(ids), (time.process_time() - c0) / len(ids)
    np.savez_compressed(store, flags=np.array(res.flags, dtype=object), **{f"m{i}": res.masks[i] for i in ids})
    return res.masks, res.flags, dt, cpu


def grade(cap: Path, masks: dict, flags: dict) -> dict:
    from nerfpose.datasets.bop_io import load_mask
    from nerfpose.labeling.scene import mask_box
    from nerfpose.metrics import mask_iou

    sd = cap / "gt" / "train" / "000001"
    ious, box_ok, labelled = [], [], []
    for i in sorted(masks):
        gt = load_mask(sd / "mask_visib" / f"{i:06d}_000000.png")
        m = masks[i]
        ious.append(mask_iou(m, gt))
        labelled.append(bool(m.any()) and not any(f in BAD_FLAGS for f in flags[i]))
        if m.any():
            (x, y, w, h), (gx, gy, gw, gh) = mask_box(m), mask_box(gt)
            box_ok.append(max(abs(x - gx), abs(y - gy), abs(x + w - gx - gw), abs(y + h - gy - gh)) <= 2)
        else:
            box_ok.append(False)
    v = np.array(ious)
    return {"frames": len(v), "median": float(np.median(v)), "p5": float(np.percentile(v, 5)), "min": float(v.min()),
            "labelled": float(np.mean(labelled)), "box2": float(np.mean(box_ok))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/work/scratch/label3"))
    ap.add_argument("--basic", default="blob,box,cylinder,thin,dark", help="project-renderer objects ('' for none)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=24, help="frames of the project-renderer captures")
    ap.add_argument("--tuning", default=",".join(TUNING), help="PBR tuning captures under WORK/pbr")
    ap.add_argument("--heldout", default=",".join(HELDOUT), help="PBR held-out captures under WORK/pbr")
    ap.add_argument("--heldout-run", action="store_true", help="measure the held-out captures too")
    ap.add_argument("--methods", default="new", help="methods graded: --as's name runs, the others' masks are stored")
    ap.add_argument("--as", dest="as_", default="new", help="the name the code as it is runs and stores under")
    ap.add_argument("--reuse", action="store_true", help="grade the stored masks of every method (no labelling)")
    ap.add_argument("--record", action="store_true", help="write the table into benchmarks/RESULTS.md")
    ap.add_argument("--section", default="label compare: board method before / after (issue 31)")
    ap.add_argument("--note", default="", help="a line written above the table (e.g. the timings of the runs reused)")
    args = ap.parse_args()
    caps = [("basic", "tuning", o, basic_capture(args.work, o, args.seed, args.frames))
            for o in filter(None, args.basic.split(","))]
    caps += [("pbr", "tuning", n, args.work / "pbr" / n) for n in filter(None, args.tuning.split(","))]
    if args.heldout_run:
        caps += [("pbr", "held-out", n, args.work / "pbr" / n) for n in filter(None, args.heldout.split(","))]
    rows = ["| renderer | set | capture | method | frames | median IoU | p5 | min | labelled | box <= 2 px | "
            "s/frame (load) | CPU-s/frame |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    print(rows[0], flush=True)
    agg: dict = {}
    for renderer, subset, name, cap in caps:
        for m in args.methods.split(","):
            masks, flags, dt, cpu = run_method(cap, m, not args.reuse, args.as_)
            g = grade(cap, masks, flags)
            load = os.getloadavg()[0]
            row = (f"| {renderer} | {subset} | {name} | {m} | {g['frames']} | {g['median']:.4f} | {g['p5']:.4f} | "
                   f"{g['min']:.4f} | {g['labelled']:.2f} | {g['box2']:.2f} | {dt:.2f} ({load:.1f}) | {cpu:.2f} |")
            rows.append(row)
            print(row, flush=True)
            agg.setdefault((renderer, subset, m), []).append(g["median"])
    for (renderer, subset, m), v in agg.items():
        print(f"mean of medians {renderer} {subset} {m}: {np.mean(v):.4f}")
    if args.record:
        import sys

        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from results import record

        body = ("Methods: see the note; IoU vs GT mask_visib; "
                "labelled = non-empty mask without hull_off_board / empty; s/frame wall time on 2 shared "
                "cores with the 1-min load average after the run (nan = masks reused). " + args.note + "\n\n"
                + "\n".join(rows) + "\n\n" + "\n".join(
                    f"- mean of medians, {r} {sub} {m}: {np.mean(v):.4f}" for (r, sub, m), v in agg.items()))
        record(args.section, body, command="python benchmarks/label_compare.py " + " ".join(
            a for a in os.sys.argv[1:] if a != "--record"))


if __name__ == "__main__":
    main()
