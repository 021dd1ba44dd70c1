"""Speed of ``nerfpose eval``: whole-run wall time (a fresh process, start-up included) and its phases
(start-up + imports, loading, each error, scoring), optionally side by side with an older commit of
this repository and with the official BOP toolkit, runs interleaved (A, B, C, A, B, C, ...).

Cases:
  lmo     ../shared/data LM-O (if present): the MegaPose+CNOS file (1,645 estimates), MSSD + MSPD, BOP19
          (the shared LM-O sample has no depth, so no VSD; the toolkit is run with MSSD + MSPD too).
  caseb   the official toolkit's timing case (/work/shared/BOP_TOOLKIT_TIMING.md), made here: a box with
          4 symmetries, a 1986-vertex cylinder with 630, a blob with none; 3 scenes x 20 images at
          640x480, GT depth rendered; 240 estimates near their GT (235 evaluated, 478 (estimate, GT)
          pairs), VSD + MSSD + MSPD, BOP19. The dataset is named ``tudl`` so that the toolkit runs it
          unchanged (tudl: objects 1-3, scenes 1-3, 640x480).

Bytecode: Python's default (compiled modules cached in ``__pycache__``; a warm-up run of nerfpose, the
toolkit's sources compiled before its run), as an installed package runs. ``--no-pyc-row`` adds a
row of this tree run with PYTHONDONTWRITEBYTECODE=1 (every module compiled at each start, as in a sandbox
that sets it).

The phases come from inside the child: ``import`` = process start to the CLI imported; ``load`` = result
CSV + dataset files; ``vsd/mssd/mspd`` = that error's seconds summed over the worker processes;
``errors`` = wall time of the whole error step; ``scoring`` = evaluate()'s time outside the error step
(checks, selection, matching, recalls); ``rest`` = writing and exit. Timings on a machine shared with
other jobs: read the medians and the ratios of runs interleaved in one invocation.

Usage: python benchmarks/eval_speed.py [--repeats 3] [--cases lmo,caseb] [--baseline REV]
           [--toolkit DIR --toolkit-python PYTHON] [--toolkit-repeats 1] [--no-pyc-row] [--no-record]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("NERFPOSE_SHARED_DATA", REPO.parent / "shared" / "data"))
LMO_CSV = "cnos-fastsammegapose_lmo-test_16ab01bd-f020-4194-9750-d42fc7f875d2.csv"
SUBPACKAGES = ("capture", "labeling", "reconstruct", "regress", "bop_eval", "datasets", "synth")

# Runs `nerfpose eval` in this fresh process and prints its phases as one JSON line on stderr.
CHILD = r"""
import json, sys, time
t_launch = float(sys.argv[1]); shim = sys.argv[2]; out = sys.argv[3]; args = sys.argv[4:]
if shim:
    sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in repr(f)]
    sys.path.insert(0, shim)
from nerfpose.app.cli import main
import nerfpose.bop_eval.cli, nerfpose.bop_eval.data as D, nerfpose.datasets.bop_io as IO
t_imp = time.time()
spent = {"load": 0.0}
def timed(f):
    def g(*a, **k):
        t0 = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            spent["load"] += time.perf_counter() - t0
    return g
D.load_eval_data = timed(D.load_eval_data)
IO.load_results_csv = timed(IO.load_results_csv)
rc = main(["eval", *args, "--out", out])
t_end = time.time()
print("PHASES " + json.dumps({"rc": rc, "import": t_imp - t_launch, "load": spent["load"], "end": t_end - t_launch}),
      file=sys.stderr)
"""


def make_caseb(root: Path) -> Path:
    """The toolkit-like synthetic case under ``root`` (dataset ``root/tudl``) -> its result CSV."""
    from nerfpose.bop_eval.synthetic import make_estimates, make_synthetic_bop
    from nerfpose.datasets.bop_io import save_results_csv

    d = make_synthetic_bop(root, name="tudl", width=640, height=480, n_scenes=3, n_images=20, n_instances=4,
                           seed=0, objects="bench")
    res = make_estimates(d, per_gt=1, seed=1, extras=False)
    csv = root / "results" / "caseb_tudl-test.csv"
    csv.parent.mkdir(parents=True, exist_ok=True)
    save_results_csv(csv, res)
    return csv


def baseline_shim(rev: str, tmp: Path) -> Path:
    """An importable copy of ``nerfpose`` at git revision ``rev`` (the package layout of pyproject)."""
    src = tmp / "base_src"
    src.mkdir()
    arch = subprocess.run(["git", "-C", str(REPO), "archive", rev], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(src)], input=arch, check=True)
    pkg = tmp / "base_pkg" / "nerfpose"
    pkg.mkdir(parents=True)
    for f in (src / "nerfpose").iterdir():
        (pkg / f.name).symlink_to(f)
    for s in SUBPACKAGES:
        if (src / s).is_dir():
            (pkg / s).symlink_to(src / s)
    return pkg.parent


#: The children's environment (set in main): bytecode cached.
ENV: dict[str, str] = dict(os.environ)


def bytecode_env(cache: bool) -> dict[str, str]:
    """os.environ with Python's default bytecode caching (``__pycache__`` beside the sources), or none."""
    env = dict(os.environ)
    env.pop("PYTHONPYCACHEPREFIX", None)
    if cache:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    else:
        env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def run_nerfpose(args: list[str], out: Path, shim: Path | None, env: dict[str, str] | None = None) -> dict:
    """One `nerfpose eval` in a fresh process -> wall, phases, CPU seconds of the process tree."""
    if out.exists():
        shutil.rmtree(out)
    c0 = os.times()
    t0 = time.time()
    p = subprocess.run([sys.executable, "-c", CHILD, repr(t0), str(shim or ""), str(out), *args],
                       capture_output=True, text=True, env=ENV if env is None else env)
    wall = time.time() - t0
    c1 = os.times()
    line = [ln for ln in p.stderr.splitlines() if ln.startswith("PHASES ")]
    if p.returncode != 0 or not line:
        raise SystemExit(f"nerfpose eval failed ({p.returncode}):\n{p.stderr[-3000:]}")
    ph = json.loads(line[-1][7:])
    score = next(out.glob("*/scores_bop19.json"))
    s = json.loads(score.read_text())
    t = s["meta"]["timing"]
    errs_wall = t.get("errors_wall_s", sum(v for k, v in t.items() if k.endswith("_s") and k != "total_s"))
    r = {"wall": wall, "cpu": (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system),
         "import": ph["import"], "load": ph["load"], "errors": errs_wall, "scoring": t["total_s"] - errs_wall,
         "workers": t.get("workers", 1)}
    for n in ("vsd", "mssd", "mspd"):
        r[n] = t.get(f"{n}_s", float("nan"))
    r["rest"] = wall - r["import"] - r["load"] - t["total_s"]
    r["scores"] = {k: v for k, v in s.items() if k.startswith("bop19_average_recall")}
    return r


def toolkit_scripts(toolkit: Path, errors: tuple[str, ...], tmp: Path) -> Path:
    """A copy of the toolkit's scripts/ whose eval_bop19_pose.py computes only ``errors`` (its list of
    errors is fixed in the script; the toolkit itself is not changed)."""
    dst = tmp / f"tk_scripts_{'_'.join(errors)}"
    if not dst.exists():
        shutil.copytree(toolkit / "scripts", dst)
        f = dst / "eval_bop19_pose.py"
        text = f.read_text()
        text = text.replace("\nparser = argparse.ArgumentParser()",
                            f"\np['errors'] = [e for e in p['errors'] if e['type'] in {errors!r}]"
                            "\nparser = argparse.ArgumentParser()", 1)
        # Its final AR averages VSD, MSSD and MSPD by name: average what was computed.
        text = text.replace('[average_recalls["vsd"], average_recalls["mssd"], average_recalls["mspd"]]',
                            "list(average_recalls.values())")
        f.write_text(text)
    return dst


def run_toolkit(toolkit: Path, python: str, scripts: Path, datasets_root: Path, csv: Path, tmp: Path) -> dict:
    """The toolkit's eval_bop19_pose.py (num_workers 1, vispy on EGL) -> wall and its scores."""
    ev = tmp / "tk_eval"
    if ev.exists():
        shutil.rmtree(ev)
    env = dict(ENV, BOP_PATH=str(datasets_root), BOP_RESULTS_PATH=str(csv.parent), BOP_EVAL_PATH=str(ev),
               BOP_NUM_WORKERS="1", PYTHONPATH=str(toolkit), EGL_PLATFORM="surfaceless",
               PATH=str(Path(python).parent) + os.pathsep + os.environ.get("PATH", ""))
    c0 = os.times()
    t0 = time.time()
    p = subprocess.run([python, str(scripts / "eval_bop19_pose.py"), f"--result_filenames={csv.name}",
                        "--num_workers=1", "--renderer_type=vispy"], capture_output=True, text=True, env=env,
                       cwd=str(toolkit))
    wall = time.time() - t0
    c1 = os.times()
    if p.returncode != 0:
        raise SystemExit(f"toolkit failed ({p.returncode}):\n{p.stderr[-3000:]}")
    calc = [float(x) for x in re.findall(r"Calculation of errors for \d+ estimates took ([0-9.]+)s", p.stderr)]
    s = json.loads((ev / csv.stem / "scores_bop19.json").read_text())
    return {"wall": wall, "cpu": (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system),
            "calc": calc, "scores": {k: v for k, v in s.items() if k.startswith("bop19_average_recall")}}


def med(rows: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cases", default="lmo,caseb")
    ap.add_argument("--baseline", help="git revision to run side by side (e.g. main)")
    ap.add_argument("--toolkit", type=Path, help="a checkout of thodan/bop_toolkit to run side by side")
    ap.add_argument("--toolkit-python", default="python", help="a Python with the toolkit's dependencies")
    ap.add_argument("--toolkit-repeats", type=int, default=1)
    ap.add_argument("--no-pyc-row", action="store_true",
                    help="also run this tree with PYTHONDONTWRITEBYTECODE=1 (no bytecode cache)")
    ap.add_argument("--no-record", action="store_true", help="print only (no benchmarks/RESULTS.md section)")
    a = ap.parse_args()
    load = os.getloadavg()
    print(f"machine: {os.cpu_count()} cores, load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f} at start "
          "(shared with other jobs: read medians and interleaved ratios)")

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ENV.clear()
        ENV.update(bytecode_env(True))
        no_pyc = bytecode_env(False)
        cases = []
        if "lmo" in a.cases:
            lmo = SHARED / "bop_results" / "lmo" / LMO_CSV
            if lmo.is_file():
                cases.append(("LM-O MegaPose, MSSD+MSPD", 1645, lmo, SHARED / "bop", ["--errors", "mssd,mspd"],
                              ("mssd", "mspd")))
            else:
                print(f"LM-O data not found under {SHARED}: skipped")
        if "caseb" in a.cases:
            t0 = time.perf_counter()
            csv = make_caseb(tmp / "caseb")
            print(f"toolkit-like case B made in {time.perf_counter() - t0:.1f} s")
            cases.append(("synthetic case B, VSD+MSSD+MSPD", 240, csv, tmp / "caseb", [], ("vsd", "mssd", "mspd")))
        shim = baseline_shim(a.baseline, tmp) if a.baseline else None

        table = ["| case | run | wall s (median) | runs | CPU s | workers | import | load | VSD | MSSD | MSPD | "
                 "errors (wall) | scoring | rest | toolkit wall / this wall | toolkit CPU / this CPU |", "|" + "---|" * 16]
        for label, n_est, csv, root, extra, errs in cases:
            args = [str(csv), "--datasets-root", str(root), *extra]
            runs: dict[str, list[dict]] = {"this tree": [], f"baseline {a.baseline}": [], "toolkit": []}
            if a.no_pyc_row:
                runs["this tree, no bytecode cache"] = []
            tk_scripts = toolkit_scripts(a.toolkit, errs, tmp) if a.toolkit else None
            if tk_scripts is not None:
                subprocess.run([a.toolkit_python, "-m", "compileall", "-q", str(a.toolkit / "bop_toolkit_lib"),
                                str(tk_scripts)], env=ENV, capture_output=True)
            run_nerfpose(args, tmp / "out_new", None)  # warm-up: the bytecode cache filled
            if shim:
                run_nerfpose(args, tmp / "out_base", shim)
            for i in range(a.repeats):
                runs["this tree"].append(run_nerfpose(args, tmp / "out_new", None))
                if shim:
                    runs[f"baseline {a.baseline}"].append(run_nerfpose(args, tmp / "out_base", shim))
                if a.no_pyc_row:
                    runs["this tree, no bytecode cache"].append(run_nerfpose(args, tmp / "out_nopyc", None, no_pyc))
                if a.toolkit and i < a.toolkit_repeats:
                    runs["toolkit"].append(run_toolkit(a.toolkit, a.toolkit_python, tk_scripts, root, csv, tmp))
                print(json.dumps({"case": label, "repeat": i, **{k: (round(v[-1]["wall"], 3) if v and len(v) > i else None)
                                                                 for k, v in runs.items()}}))
            new = runs["this tree"]
            for name, rows in runs.items():
                if not rows:
                    continue
                if name == "toolkit":
                    ratio = med(rows, "wall") / med(new, "wall")
                    cpu_ratio = med(rows, "cpu") / med(new, "cpu")
                    calc = " / ".join(f"{x:.1f}" for x in rows[0]["calc"])
                    table.append(f"| {label} | official toolkit (num_workers 1; error calc {calc} s) | "
                                 f"{med(rows, 'wall'):.1f} | {len(rows)} | {med(rows, 'cpu'):.1f} | 1 | | | | | | | | | "
                                 f"**{ratio:.1f}** | {cpu_ratio:.1f} |")
                    # The toolkit's script also writes bop19_average_recall (the mean of what it computed).
                    keys = set(new[0]["scores"]) | {k for k in rows[0]["scores"] if k != "bop19_average_recall"}
                    same = all(rows[0]["scores"].get(k) == new[0]["scores"].get(k) for k in keys)
                    print(f"{label}: toolkit scores {rows[0]['scores']}; this tree {new[0]['scores']}; "
                          f"identical: {same}")
                    continue
                cells = [f"{med(rows, 'wall'):.3f}", str(len(rows)), f"{med(rows, 'cpu'):.2f}", str(rows[0]["workers"])]
                cells += ["" if (k in ("vsd", "mssd", "mspd") and k not in errs) else f"{med(rows, k):.3f}"
                          for k in ("import", "load", "vsd", "mssd", "mspd", "errors", "scoring", "rest")]
                table.append(f"| {label} ({n_est} estimates) | {name} | " + " | ".join(cells) + " | | |")
            if shim:
                r = med(runs[f"baseline {a.baseline}"], "wall") / med(new, "wall")
                print(f"{label}: baseline {a.baseline} / this tree wall = {r:.2f}")
                if runs[f"baseline {a.baseline}"][0]["scores"] != new[0]["scores"]:
                    print(f"{label}: SCORES DIFFER from the baseline")
        load = os.getloadavg()
        note = (f"\nLoad average at the end {load[0]:.1f} (2 cores shared with other developers' jobs). Toolkit idle "
                "figure for case B (BOP_TOOLKIT_TIMING.md, 2026-12-24): 66 s wall; 54-61 s (2026-12-13). Bytecode "
                "cached (Python's default; a warm-up run first) for every run unless the row says otherwise. The "
                "toolkit's wall / CPU ratio shows the load: compare CPU seconds too.\n")
        body = "\n".join(table) + "\n" + note
        print(body)
        if not a.no_record:
            sys.path.insert(0, str(Path(__file__).resolve().parent))
            from results import record

            record("eval speed (nerfpose eval vs the official toolkit)", body)


if __name__ == "__main__":
    main()
