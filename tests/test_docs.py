"""The documentation site builds without a warning, and its getting-started example runs."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_mkdocs_build_strict(tmp_path: Path) -> None:
    pytest.importorskip("mkdocs", reason="mkdocs is not installed (the docs extra)")
    pytest.importorskip("mkdocstrings", reason="mkdocstrings is not installed (the docs extra)")
    pytest.importorskip("material", reason="mkdocs-material is not installed (the docs extra)")
    site = tmp_path / "site"
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "WARNING" not in proc.stderr, proc.stderr[-4000:]
    cli = (site / "cli" / "index.html").read_text()
    for command in ("netmorl train", "netmorl sweep", "netmorl reproduce paper", "netmorl front"):
        assert command in cli  # the help text of every command was generated
    study = (site / "study" / "index.html").read_text()
    assert "exact central MGDA" in study and "paper/plots/3_3_2_objectives.png" in study
    assert (site / "study" / "paper" / "plots" / "3_3_2_objectives.png").is_file()
    assert "preset" in (site / "gtmoac" / "index.html").read_text()


def test_getting_started_example_runs() -> None:
    """The first custom environment of docs/index.md, executed as written."""
    text = (ROOT / "docs" / "index.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1
    namespace: dict[str, object] = {}
    exec(compile(blocks[0], "docs/index.md", "exec"), namespace)  # noqa: S102
    state = namespace["state"]
    env = namespace["env"]
    assert state.theta.shape == (env.spec.n, env.spec.num_states, env.spec.num_actions)


def test_maths_renders_offline() -> None:
    """Every script the site loads is shipped in docs/ (MathJax included): no network."""
    text = (ROOT / "mkdocs.yml").read_text()
    scripts = re.findall(r"^extra_javascript:\n((?:  - .*\n)+)", text, re.M)
    assert scripts, "mkdocs.yml lists no extra_javascript"
    paths = [line.split("- ", 1)[1].split("#")[0].strip() for line in scripts[0].splitlines()]
    assert "javascripts/mathjax/tex-svg.js" in paths
    for path in paths:
        assert "://" not in path, path
        assert (ROOT / "docs" / path).is_file(), path
    shipped = ROOT / "docs" / "javascripts" / "mathjax" / "tex-svg.js"
    assert "MathJax" in shipped.read_text()[:200_000]
