"""Benchmark of the SH core on 1M random directions (medians of repeated runs, ms).

    .venv/bin/python scripts/bench_sh.py [--n 1000000] [--repeat 7]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from prt_addon.core import sh  # noqa: E402


def median_ms(fn, repeat: int) -> float:
    fn()  # warm-up: page faults of the first allocation are not the code's cost
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1_000_000)
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(args.n, 3))
    sin_alpha = rng.uniform(0.0, 1.2, size=args.n)
    rows = [
        (f"eval_basis order {o}", lambda o=o: sh.eval_basis(dirs, o)) for o in (3, 4, 8)
    ] + [
        ("clamped_cosine_coeffs order 4", lambda: sh.clamped_cosine_coeffs(dirs, 4)),
        ("sphere_light_coeffs order 8", lambda: sh.sphere_light_coeffs(dirs, sin_alpha, 8)),
    ]
    print(f"| {args.n:,} directions | median ms ({args.repeat} runs) |")
    print("|---|---:|")
    for name, fn in rows:
        print(f"| {name} | {median_ms(fn, args.repeat):.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
