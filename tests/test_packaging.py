"""Test extras stay lean (MAVProxy in its own extra) and CI still installs and runs it."""

from __future__ import annotations

import subprocess
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_mavproxy_has_its_own_extra_and_test_does_not_pull_it():
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    assert not any(d.lower().startswith("mavproxy") for d in extras["test"])
    assert [d.split(">")[0] for d in extras["mavproxy"]] == ["MAVProxy"]
    assert "chua-mission[test,mavproxy]" in extras["dev"]


def test_ci_installs_the_mavproxy_extra_and_exports_chua_sitl(tmp_path):
    script = (ROOT / ".ci" / "run").read_text()
    assert "pip install -e '.[test,mavproxy]'" in script
    # run the CHUA_SITL lines alone, from a fake repository beside a fake shared/sitl
    start = script.index("if [ -d ../shared/sitl ]")
    lines = script[start:script.index("fi\n", start) + 3]
    repo, sitl = tmp_path / "repo", tmp_path / "shared" / "sitl"
    repo.mkdir()
    probe = f"{lines}\necho \"[$CHUA_SITL]\"\n"
    out = subprocess.run(["bash", "-uc", "CHUA_SITL=; " + probe], cwd=repo,
                         capture_output=True, text=True, timeout=30)
    assert out.stdout.strip().endswith("[]")  # no folder: nothing set
    sitl.mkdir(parents=True)
    out = subprocess.run(["bash", "-uc", "CHUA_SITL=; " + probe + "env | grep ^CHUA_SITL="],
                         cwd=repo, capture_output=True, text=True, timeout=30)
    assert f"[{sitl}]" in out.stdout and f"CHUA_SITL={sitl}" in out.stdout
