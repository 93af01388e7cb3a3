"""Time to write a render's CSV tables: ``bio2haptic.io.write_csv`` against two other ways.

    python benchmarks/csv_write.py [--case infusion_medium]

Renders the case once, then writes its ``closed_loop.csv`` (all numbers) and
``reference.csv`` (numbers and the phase as text) three ways: ``write_csv`` (a table of
floats only by ``numpy.savetxt`` under pandas' header, a mixed table by pandas ``to_csv``
of floats formatted beforehand with ``%.7g``), pandas ``to_csv`` with
``float_format="%.7g"``, and ``numpy.savetxt`` of the numeric columns alone (no text, no
quoting). Prints the best of three runs each and the ratios; the files of the first two
are checked to be identical.
"""

from __future__ import annotations

import argparse
import filecmp
import tempfile
import time
from pathlib import Path

import numpy as np

from bio2haptic import load_case, load_knob, render
from bio2haptic.io import write_csv
from bio2haptic.pipeline import _reference_table

REPEATS = 3


def best_of(write) -> float:
    times = []
    for _ in range(REPEATS):
        started = time.perf_counter()
        write()
        times.append(time.perf_counter() - started)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", default="infusion_medium")
    args = parser.parse_args()
    rendering = render(load_case(args.case), load_knob("mrf_knob"))
    tables = {"closed_loop": rendering.closed_loop[list(rendering.loop_columns)],
              "reference": _reference_table(rendering)}
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        for name, table in tables.items():
            ours = best_of(lambda: write_csv(folder / "ours.csv", table))
            pandas_format = best_of(lambda: table.to_csv(folder / "pandas.csv", index=False, float_format="%.7g",
                                                         lineterminator="\n"))
            same = filecmp.cmp(folder / "ours.csv", folder / "pandas.csv", shallow=False)
            numeric = table.select_dtypes("number")
            savetxt = best_of(lambda: np.savetxt(folder / "savetxt.csv", numeric.to_numpy(dtype=float), fmt="%.7g",
                                                 delimiter=",", header=",".join(numeric.columns), comments=""))
            print(f"{name}.csv of {args.case}: {len(table)} rows x {table.shape[1]} columns; write_csv {ours:.2f} s, "
                  f"to_csv(float_format) {pandas_format:.2f} s ({pandas_format / ours:.1f}x), "
                  f"savetxt of the {numeric.shape[1]} numeric columns {savetxt:.2f} s ({savetxt / ours:.2f}x); "
                  f"write_csv and to_csv files identical: {same}")


if __name__ == "__main__":
    main()
