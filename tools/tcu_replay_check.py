"""Bit-identity and speed check of TcuApp.step on recorded closed-loop inputs.

    python tools/tcu_replay_check.py record INPUTS.pkl        # TcuInputs of 3 scenarios, seed 1
    python tools/tcu_replay_check.py replay INPUTS.pkl OUT.pkl  # fresh TcuApp, 5 timed replays
    python tools/tcu_replay_check.py compare A.pkl B.pkl      # TcuOutputs field by field, ==

Run `replay` on main and on a branch with the same INPUTS.pkl, then `compare`: a change that
is meant to be speed only must print IDENTICAL. Timing: process CPU time, median of 5 runs
(set OPENBLAS_NUM_THREADS=1 for steadier figures: OpenBLAS worker threads add CPU time).
"""

from __future__ import annotations

import dataclasses
import math
import pickle
import sys
import time

SCENARIOS = ("launch_flat", "launch_uphill", "repeated_launches")


def record(path: str) -> None:
    from hil.paper.bench import closed_loop_data

    data = {}
    for name in SCENARIOS:
        d = closed_loop_data(name, 1)
        data[name] = (d.inputs, d.tcu_params)
    with open(path, "wb") as f:
        pickle.dump(data, f)


def replay(inputs_path: str, out_path: str) -> None:
    from firmware_sim.tcu.app import TcuApp

    with open(inputs_path, "rb") as f:
        data = pickle.load(f)
    outs = {}
    for name, (inputs, params) in data.items():
        times = []
        for _ in range(5):
            app = TcuApp(params)
            t0 = time.process_time()
            run = [app.step(x) for x in inputs]
            times.append((time.process_time() - t0) / len(inputs) * 1e6)
        outs[name] = run
        print(f"{name}: {len(inputs)} steps, median {sorted(times)[2]:.1f} us/step")
    with open(out_path, "wb") as f:
        pickle.dump(outs, f)


def _same(a: object, b: object) -> bool:
    nan = isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)
    return nan or (type(a) is type(b) and a == b)


def compare(path_a: str, path_b: str) -> int:
    with open(path_a, "rb") as f:
        a = pickle.load(f)
    with open(path_b, "rb") as f:
        b = pickle.load(f)
    diffs = 0
    worst: dict[tuple[str, str], tuple[int, float]] = {}  # (scenario, field): (count, max |diff|)
    for name in a:
        if len(a[name]) != len(b[name]):
            print(f"{name}: {len(a[name])} vs {len(b[name])} steps")
            diffs += 1
            continue
        for i, (x, y) in enumerate(zip(a[name], b[name], strict=True)):
            for fld in dataclasses.fields(x):
                u, v = getattr(x, fld.name), getattr(y, fld.name)
                if not _same(u, v):
                    diffs += 1
                    if diffs <= 10:
                        print(f"DIFF {name} step {i} {fld.name}: {u!r} vs {v!r}")
                    count, big = worst.get((name, fld.name), (0, 0.0))
                    worst[(name, fld.name)] = (count + 1, max(big, abs(float(u) - float(v))))
    for (name, fld_name), (count, big) in worst.items():
        print(f"  {name} {fld_name}: {count} steps differ, max |diff| {big:.3g}")
    print("IDENTICAL" if diffs == 0 else f"{diffs} differences")
    return 1 if diffs else 0


if __name__ == "__main__":
    cmd, *args = sys.argv[1:]
    if cmd == "record":
        record(*args)
    elif cmd == "replay":
        replay(*args)
    else:
        sys.exit(compare(*args))
