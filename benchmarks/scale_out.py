"""Scale-out of ``nerfpose leaderboard --ray``: one leaderboard, one process against 1, 2, ... Ray workers.

The leaderboard: ``--files`` result CSVs (perturbed GT of a synthetic BOP dataset made in a temporary
folder, a different noise and seed per method) on ``--scenes`` x ``--images`` target images at
WIDTHxHEIGHT with rendered depth, BOP19 errors (VSD, MSSD, MSPD), no cache. For each worker count N a
fresh local Ray (``ray.init(num_cpus=N)``) is started, timed, used and shut down; the runs are
interleaved (one process, N=1, N=2, ..., repeated) and the medians reported. Every run's scores are
checked equal to the one-process run's, to the bit.

Figures: wall time of the evaluation in the steady state (the second run on a started Ray: the first
one shares the CPUs with Ray's own agents, busy for a while after ``ray.init``), speed-up against one
process, the first run's wall, the Ray start-up (``ray.init`` plus a first task on each worker that imports the evaluator) and the speed-up with it.
Then the cost model, from the one-process run's split into error work (the tasks' share, per image)
and driver work (parsing, checking, matching, scoring: serial, per image), and the measured per-task
overhead (the round trip of an empty chunk task with its arguments):

    T(F files, I images, W workers) = start-up + max(F I d, (F I e + n_tasks o) / W)

(the driver's threads score one file while the tasks of the others run)
with n_tasks = F max(I / 64, 2 W) (ray_eval's chunking); printed for 100 files x 5,000 images on 64
workers, with the part that dominates.

Usage: python benchmarks/scale_out.py [--files 10] [--workers 1,2] [--repeats 2] [--width 480 --height 360]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def make_leaderboard(tmp: Path, files: int, scenes: int, images: int, width: int, height: int) -> tuple[Path, list[Path]]:
    from nerfpose.bop_eval.synthetic import make_estimates, make_synthetic_bop
    from nerfpose.datasets.bop_io import format_results_csv

    d = make_synthetic_bop(tmp, name="synthbop", width=width, height=height, n_scenes=scenes, n_images=images,
                           n_instances=4, seed=3)
    paths = []
    for i in range(files):
        p = tmp / f"m{i:02d}_synthbop-test.csv"
        p.write_text(format_results_csv(make_estimates(d, per_gt=3, seed=100 + i, rot_noise_deg=1.0 + 1.5 * i,
                                                       t_noise_mm=1.5 + 2.0 * i)))
        paths.append(p)
    return tmp, paths


def run_board(paths: list[Path], root: Path, errors_fn=None, threads: int = 1) -> tuple[float, list, float]:
    """(wall s, entries, sum of the error computation's wall over the files) of one uncached leaderboard."""
    from nerfpose.bop_eval import leaderboard as lb

    t0, c0 = time.perf_counter(), time.process_time()
    entries = lb.evaluate_many(paths, root, None, ("vsd", "mssd", "mspd"), ("bop19",), errors_fn=errors_fn,
                               threads=threads)
    wall = time.perf_counter() - t0
    run_board.cpu_s = time.process_time() - c0  # this process's CPU seconds (the driver's, under Ray)
    return wall, entries, sum(e.out["timing"]["errors_wall_s"] for e in entries)


#: Seconds a warm-up task holds its worker, so that each of the N workers gets one (subtracted).
WARM_HOLD_S = 0.5


def _warm_up() -> int:
    import nerfpose.bop_eval.evaluate  # noqa: F401
    import nerfpose.bop_eval.vsd_render  # noqa: F401
    import nerfpose.render  # noqa: F401

    time.sleep(WARM_HOLD_S)
    return os.getpid()


def _empty_chunk(data, res, needed, pair_row, pair_gt) -> int:
    return len(pair_row)


def task_round_trip(ray, fn, csv: Path, root: Path, n: int = 30) -> float:
    """Seconds per chunk task that does no work, given the same kind of arguments (object-store
    references of the dataset and of a file's estimates, a chunk's index arrays), run one at a time."""
    import numpy as np

    from nerfpose.bop_eval.data import load_eval_data
    from nerfpose.datasets.bop_io import load_results_csv

    data = load_eval_data(root, "synthbop", "test")
    res = load_results_csv(csv)
    dref, rref = fn.data_ref(data, ("vsd", "mssd", "mspd")), ray.put(res)
    task = ray.remote(_empty_chunk)
    idx = np.arange(min(len(res), 64))
    needed = {k: np.ones(len(idx), bool) for k in ("vsd", "mssd", "mspd")}
    ray.get(task.remote(dref, rref, needed, idx, idx))
    t0 = time.perf_counter()
    for _ in range(n):
        ray.get(task.remote(dref, rref, needed, idx, idx))
    return (time.perf_counter() - t0) / n


def scores(entries) -> list:
    return [json.dumps({k: v for k, v in e.out.items() if k not in ("timing", "result_file")}, sort_keys=True)
            for e in entries]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--files", type=int, default=10)
    ap.add_argument("--scenes", type=int, default=2)
    ap.add_argument("--images", type=int, default=20, help="images per scene")
    ap.add_argument("--width", type=int, default=480)
    ap.add_argument("--height", type=int, default=360)
    ap.add_argument("--workers", default="1,2", help="comma-separated Ray worker counts")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--no-record", action="store_true", help="print only (do not write benchmarks/RESULTS.md)")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import ray

    from nerfpose.bop_eval.ray_eval import RayErrors

    global _warm
    _warm = ray.remote(_warm_up)

    workers = [int(w) for w in args.workers.split(",")]
    tmp = Path(tempfile.mkdtemp(prefix="scale_out_"))
    t0 = time.perf_counter()
    root, paths = make_leaderboard(tmp, args.files, args.scenes, args.images, args.width, args.height)
    n_img = args.scenes * args.images
    print(f"{len(paths)} result files, {n_img} target images at {args.width}x{args.height} "
          f"(made in {time.perf_counter() - t0:.1f} s)", flush=True)

    one_walls, one_err, one_cpu = [], [], []
    load0 = os.getloadavg()[0]
    runs: dict[int, dict[str, list]] = {w: {"wall": [], "first": [], "start": [], "tasks": [], "rtt": []}
                                        for w in workers}
    ref = None
    for rep in range(args.repeats):
        wall, entries, err = run_board(paths, root)
        one_walls.append(wall)
        one_err.append(err)
        one_cpu.append(run_board.cpu_s)
        ref = ref or scores(entries)
        assert scores(entries) == ref
        print(f"[{rep}] one process: {wall:.2f} s (errors {err:.2f} s, CPU {run_board.cpu_s:.2f} s)", flush=True)
        for w in workers:
            t0 = time.perf_counter()
            ray.init(num_cpus=w, include_dashboard=False, log_to_driver=False, configure_logging=False)
            pids = ray.get([_warm.remote() for _ in range(w)])  # the workers are up, the evaluator imported
            start = time.perf_counter() - t0 - WARM_HOLD_S
            if len(set(pids)) < w:
                print(f"warning: the warm-up reached {len(set(pids))} of {w} workers", flush=True)
            try:
                walls = []
                for _ in range(2):  # the first run after the start, then the steady state
                    fn = RayErrors(ray)
                    wall, entries, _ = run_board(paths, root, errors_fn=fn, threads=len(paths))
                    if scores(entries) != ref:
                        raise SystemExit(f"scores with {w} Ray workers differ from one process")
                    walls.append(wall)
                runs[w]["tasks"].append(fn.tasks)
                runs[w]["rtt"].append(task_round_trip(ray, fn, paths[0], root))
            finally:
                ray.shutdown()
            runs[w]["first"].append(walls[0])
            runs[w]["wall"].append(walls[1])
            runs[w]["start"].append(start)
            print(f"[{rep}] Ray {w} worker(s): start-up {start:.2f} s, first run {walls[0]:.2f} s, second "
                  f"{walls[1]:.2f} s, {fn.tasks} tasks", flush=True)

    med = statistics.median
    one = med(one_walls)
    rows = ["| run | wall s, steady (median) | speed-up | Ray start-up s | first run after the start s | "
            "speed-up of start-up + first run | tasks |",
            "|---|---|---|---|---|---|---|",
            f"| one process | {one:.2f} (CPU {med(one_cpu):.2f}) | 1.00 | - | - | - | - |"]
    for w in workers:
        r = runs[w]
        wl, st, fi = med(r["wall"]), med(r["start"]), med(r["first"])
        rows.append(f"| Ray, {w} worker(s) | {wl:.2f} | {one / wl:.2f} | {st:.2f} | {fi:.2f} | {one / (fi + st):.2f} | "
                    f"{r['tasks'][0]} |")
    # cost model
    nf, ni = len(paths), n_img
    e = med(one_err) / (nf * ni)  # error work per image (s)
    d = max(0.0, (one - med(one_err)) / (nf * ni))  # driver work per image (s), serial
    w1 = workers[0]
    o = med(runs[w1]["rtt"])  # a chunk task's round trip, its arguments included, no work
    start = med(runs[workers[-1]]["start"])
    nf2, ni2, nw2 = 100, 5000, 64
    tasks2 = nf2 * max(math.ceil(ni2 / 64), 2 * nw2)
    drv, work = nf2 * ni2 * d, (nf2 * ni2 * e + tasks2 * o) / nw2
    one2 = nf2 * ni2 * (d + e)
    model = [
        "",
        f"Cost model from these runs: error work e = {1000 * e:.2f} ms per image, driver work (serial) "
        f"d = {1000 * d:.2f} ms per image (an upper bound: it includes the one-off loading of the dataset), task overhead o = {1000 * o:.1f} ms (round trip of an empty chunk "
        f"task with its arguments, one after the other on {w1} worker(s)), start-up "
        f"{start:.1f} s. For 100 files x 5,000 images on 64 workers ({tasks2} tasks): "
        f"{start:.0f} s + max(driver {drv:.0f} s, tasks {work:.0f} s) = {start + max(drv, work):.0f} s, against "
        f"{one2:.0f} s in one process ({one2 / (start + max(drv, work)):.1f}x); "
        + ("the serial driver part (parsing, matching, scoring in the calling process) dominates: the "
           "next step is scoring in tasks too." if drv > work else "the tasks dominate: more workers help."),
        "",
        f"Data: {nf} synthetic result files (make_estimates seeds 100-{100 + nf - 1}), {ni} target images "
        f"({args.scenes} scenes x {args.images}) at {args.width}x{args.height}, 4 instances per image, errors "
        f"vsd,mssd,mspd, no cache; {args.repeats} interleaved repeats; scores equal to one process in every "
        "run. A timing benchmark (no tuning/held-out split). The 2-core machine is shared: the load average "
        f"was {load0:.1f} at the start and {os.getloadavg()[0]:.1f} at the end; the one process's CPU seconds "
        "against its wall show the share of a core it got.",
    ]
    table = "\n".join(rows + model)
    print(table)
    if not args.no_record:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from results import record

        record("scale_out: leaderboard on local Ray workers", table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
