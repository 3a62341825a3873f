"""Reconstruct every stack of a folder on a Dask cluster.

    python examples/dask_batch.py IN_DIR OUT_DIR [--workers N] [--scheduler ADDRESS]

Reads every stack ``IN_DIR/NAME.npy`` (with its sidecar ``NAME.json``; what
``multicapture reconstruct --out-dir`` takes from a folder), reconstructs it
with auto motion and the blue estimator, and writes ``OUT_DIR/NAME.exr`` and
``OUT_DIR/NAME.var.npy`` (the bytes ``multicapture reconstruct --out NAME.exr
--variance NAME.var.npy`` writes).

- Cluster: without ``--scheduler`` a ``LocalCluster`` of ``--workers``
  processes (default 2) on this machine; with it, the running scheduler at
  ADDRESS (``tcp://host:8786``), whose workers must have ``multicapture``
  installed and see IN_DIR and OUT_DIR at the same paths.
- Atomic: each file is written to a temporary beside it and renamed; the
  variance first, the image last, so an existing ``NAME.exr`` means both
  files are complete.
- Resumable: a stack whose ``NAME.exr`` and ``NAME.var.npy`` exist is
  skipped; run the same command again after a stop.
- A worker that dies (killed, out of memory) loses only its stack in
  progress: the scheduler gives it to another worker (the nanny restarts the
  dead one) and it is redone from the start. Temporaries it left are removed
  when the run ends.
- Progress: a tqdm bar; then one line per stack with its time and worker,
  and a summary. Exit status 1 if any stack failed (each is named).

Needs ``pip install ./crates/multicapture-py "dask[distributed]" tqdm``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path


def reconstruct_one(npy: str, out_dir: str) -> dict:
    """Runs on a worker: one stack in, NAME.var.npy then NAME.exr out."""
    import multicapture as mc

    started = time.perf_counter()
    name = Path(npy).stem
    out = Path(out_dir)
    result = mc.reconstruct(mc.load(npy), motion="auto", estimator="blue")
    result.save(out / f"{name}.exr", variance=out / f"{name}.var.npy")
    return {"name": name, "seconds": time.perf_counter() - started, "pid": os.getpid()}


def outputs(out_dir: Path, name: str) -> list[Path]:
    return [out_dir / f"{name}.var.npy", out_dir / f"{name}.exr"]


def remove_temporaries(out_dir: Path, names: list[str]) -> int:
    """Removes what writers killed half-way left: the library's temporaries
    are `.TARGET.PID.N.tmp` beside TARGET. Only call with no writer running."""
    removed = 0
    for name in names:
        for target in outputs(out_dir, name):
            for tmp in out_dir.glob(f".{target.name}.*.tmp"):
                tmp.unlink(missing_ok=True)
                removed += 1
    return removed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("in_dir", type=Path, help="folder of NAME.npy stacks with NAME.json sidecars")
    ap.add_argument("out_dir", type=Path, help="folder for NAME.exr and NAME.var.npy")
    ap.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (default 2)")
    ap.add_argument("--scheduler", help="address of a running Dask scheduler instead of a LocalCluster")
    args = ap.parse_args(argv)

    import multicapture as mc
    from dask.distributed import Client, LocalCluster, as_completed
    from tqdm import tqdm

    if not args.in_dir.is_dir():
        print(f"error: {args.in_dir}: not a folder", file=sys.stderr)
        return 1
    args.out_dir.mkdir(parents=True, exist_ok=True)
    stacks = mc.stacks_in(args.in_dir)
    names = [Path(s).stem for s in stacks]
    # a run stopped earlier (killed as a whole) may have left temporaries
    remove_temporaries(args.out_dir, names)
    todo = [(s, n) for s, n in zip(stacks, names) if not all(p.exists() for p in outputs(args.out_dir, n))]
    print(f"{len(stacks)} stacks in {args.in_dir}: {len(stacks) - len(todo)} done already, {len(todo)} to do")
    if not todo:
        return 0

    if args.scheduler:
        cluster, client = None, Client(args.scheduler)
    else:
        cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    try:
        pids = sorted(client.run(os.getpid).values())
        print(f"workers: {len(pids)} (pids {' '.join(map(str, pids))})", flush=True)
        t0 = time.perf_counter()
        futures = {
            client.submit(reconstruct_one, s, str(args.out_dir.resolve()), key=f"reconstruct-{n}", pure=False): n
            for s, n in todo
        }
        done, failed = [], []
        with tqdm(total=len(futures), unit="stack", desc="reconstruct") as bar:
            for fut in as_completed(futures):
                if fut.status == "finished":
                    done.append(fut.result())
                else:
                    failed.append((futures[fut], fut.exception()))
                bar.update(1)
        wall = time.perf_counter() - t0
        redone = client.run_on_scheduler(
            lambda dask_scheduler, keys=[f.key for f in futures]: sorted(
                k for k in keys if k in dask_scheduler.tasks and dask_scheduler.tasks[k].suspicious > 0
            )
        )
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    remove_temporaries(args.out_dir, names)

    for r in sorted(done, key=lambda r: r["name"]):
        print(f"{r['name']}: {r['seconds']:.2f} s (worker pid {r['pid']})")
    for key in redone:
        print(f"redone after a lost worker: {key.removeprefix('reconstruct-')}")
    for name, exc in failed:
        print(f"error: {name}: {exc}", file=sys.stderr)
    if done:
        secs = [r["seconds"] for r in done]
        print(f"{len(done)} reconstructed in {wall:.2f} s on the cluster: "
              f"{statistics.mean(secs):.2f} s per stack (median {statistics.median(secs):.2f}, "
              f"max {max(secs):.2f}), {len(failed)} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
