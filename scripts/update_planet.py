"""Redraw docs/results/planet100k_{curves.png,table.md} from docs/results/planet100k_runs and paste the table
into docs/results.md between its ``<!-- planet100k-table ... -->`` and ``<!-- /planet100k-table -->`` lines.

``python scripts/update_planet.py`` (after copying a finished run's done.json, config.json and evaluations.npz
into docs/results/planet100k_runs/<agent>/seed_N/)."""

import shutil
import subprocess
import sys
from pathlib import Path

root = Path(__file__).resolve().parents[1]
runs = root / "docs/results/planet100k_runs"
subprocess.run(
    [sys.executable, "-m", "sb3_pointcloud.experiments.planet_figure", str(runs)],
    cwd=root,
    check=True,
    capture_output=True,
)
for name in ("planet100k_curves.png", "planet100k_table.md"):
    shutil.move(runs / name, root / "docs/results" / name)
table = (root / "docs/results/planet100k_table.md").read_text().rstrip("\n")
md = root / "docs/results.md"
text = md.read_text()
start = text.index("\n", text.index("<!-- planet100k-table")) + 1
end = text.index("<!-- /planet100k-table -->")
md.write_text(text[:start] + table + "\n" + text[end:])
print(table)
