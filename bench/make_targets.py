"""Generate examples/data/targets_{K}.csv for rover_targets.mdp (run once; the files are committed).

15 targets are placed uniformly at random (fixed seed) on the 50x50 grid, away
from the rocks and the exit; the files for K = 3, 5, 8, 10 are the first K rows
of the same draw, so the instances are nested.
"""

import csv
import sys
from pathlib import Path

import numpy as np

SEED = 20231005  # the date of the reference's case013 data file
N = 50
EXIT = (10, 10)
ROCKS = {(5, 5), (5, 6), (6, 5), (6, 6)}


def main(out_dir: Path) -> None:
    rng = np.random.default_rng(SEED)
    cells = []
    while len(cells) < 15:
        x, y = (int(v) for v in rng.integers(1, N + 1, size=2))
        if (x, y) in ROCKS or (x, y) == EXIT or (x, y) in cells:
            continue
        cells.append((x, y))
    values = rng.integers(2, 11, size=15) * 5  # 10 .. 50 in steps of 5
    for k in (3, 5, 8, 10, 15):
        path = out_dir / f"targets_{k}.csv"
        with path.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["x", "y", "value"])
            for (x, y), v in zip(cells[:k], values[:k], strict=True):
                w.writerow([x, y, int(v)])
        print(f"wrote {path}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent.parent / "examples" / "data")
