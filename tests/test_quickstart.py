"""docs/quickstart.md runs as written: its Python block, in an empty directory, builds the cart's
map, writes and loads it, and the C++ controller brings the cart from the wall to the origin."""
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_quickstart_script_runs_and_controls_the_cart(tmp_path):
    text = (ROOT / "docs" / "quickstart.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1 and len(blocks[0].splitlines()) <= 30
    script = tmp_path / "quickstart.py"
    script.write_text(blocks[0])
    r = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "cart.modemap").is_file()
    sequences = int(re.search(r"^(\d+) mode sequences$", r.stdout, flags=re.M).group(1))
    assert sequences >= 5                        # the walls make it hybrid
    m = re.search(r"final state \[\s*(\S+)\s+(\S+)\s*\] \| steps (\d+) \| QPs (\d+)", r.stdout)
    assert m, r.stdout
    x = [float(m.group(1)), float(m.group(2))]
    assert abs(x[0]) < 0.01 and abs(x[1]) < 0.01, r.stdout   # from (0.25, 0.5) in the wall
    assert int(m.group(3)) == 100 and int(m.group(4)) >= 100
