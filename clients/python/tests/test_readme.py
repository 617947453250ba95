"""The README's "From Python" block, run literally against a live server (only its address
replaced), from the repository's top folder: it prints exactly its `# =>` lines."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from conftest import REPO

import handover_client


def from_python_block() -> str:
    readme = (REPO / "README.md").read_text()
    section = readme.split("## From Python\n", 1)[1].split("\n## ", 1)[0]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


def test_the_readme_python_block_prints_what_it_documents(start_server) -> None:
    block = from_python_block()
    expected = [
        line.strip().removeprefix("# => ") for line in block.splitlines() if line.strip().startswith("# => ")
    ]
    assert len(expected) >= 5, "the block documents its output"
    assert "http://127.0.0.1:8080" in block
    server = start_server()
    run = subprocess.run(
        [sys.executable, "-c", block.replace("http://127.0.0.1:8080", server.url)],
        cwd=REPO,
        # The package under test, installed or not.
        env={**os.environ, "PYTHONPATH": str(Path(handover_client.__file__).parents[1])},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.splitlines() == expected
