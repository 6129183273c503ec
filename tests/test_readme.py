"""The README's quickstart is the contract CI runs: keep them in step."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _quickstart() -> list[str]:
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## Quickstart.*?```bash\n(.*?)```", text, re.S)
    assert block, "README has no Quickstart bash block"
    return [line for line in block.group(1).splitlines() if line.strip()]


def test_quickstart_is_two_commands_and_ci_runs_the_test_one() -> None:
    main_job, tests = _quickstart()
    assert "dsttrain demo" in main_job and main_job.startswith("python3 -m venv .venv")
    assert "pytest" in tests
    ci = (ROOT / ".ci" / "run").read_text()
    assert tests.replace("pip install", "pip install -q") in ci
