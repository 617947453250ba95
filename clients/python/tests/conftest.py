"""A real `handover serve` per test module (or per test, for special settings), on a free
loopback port with a temporary models directory holding the repository's demo model.

The binary is `$HANDOVER_BIN`, by default `target/debug/handover` of the repository (build it
with `cargo build --bin handover`); a relative `HANDOVER_BIN` is taken from the repository's
top folder.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parents[3]
EXAMPLES = REPO / "examples"


def handover_bin() -> Path:
    path = Path(os.environ.get("HANDOVER_BIN") or "target/debug/handover")
    return path if path.is_absolute() else REPO / path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """One `handover serve` process; `start()` waits until `/healthz` answers."""

    def __init__(self, models_dir: Path, *args: str, port: int | None = None) -> None:
        self.models_dir, self.args = models_dir, list(args)
        self.port = port or free_port()
        self.process: subprocess.Popen[bytes] | None = None
        self.log = models_dir.parent / f"server-{self.port}.log"

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> Server:
        binary = handover_bin()
        if not binary.exists():
            raise RuntimeError(f"{binary} not found: run `cargo build --bin handover` or set HANDOVER_BIN")
        env = {k: v for k, v in os.environ.items() if not k.startswith("HANDOVER_")}
        env["HANDOVER_LOG"] = "warn"
        with open(self.log, "ab") as log:
            self.process = subprocess.Popen(
                [
                    str(binary),
                    "serve",
                    "--addr",
                    f"127.0.0.1:{self.port}",
                    "--models-dir",
                    str(self.models_dir),
                    *self.args,
                ],
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
            )
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(
                    f"handover serve exited with {self.process.returncode}: {self.log.read_text()}"
                )
            try:
                if httpx.get(self.url + "/healthz", timeout=1).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.05)
        self.stop()
        raise RuntimeError(f"handover serve did not answer within 30 s: {self.log.read_text()}")

    def stop(self) -> None:
        """SIGTERM (the server closes sessions with 1001), then waits for the exit."""
        if self.process is None or self.process.poll() is not None:
            return
        self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=5)


def models_dir_with_demo(root: Path) -> Path:
    models = root / "models"
    models.mkdir()
    shutil.copy(REPO / "models" / "demo.model.json", models / "demo.model.json")
    return models


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """A server shared by the tests that do not change its settings."""
    server = Server(models_dir_with_demo(tmp_path_factory.mktemp("shared"))).start()
    yield server
    server.stop()


@pytest.fixture
def start_server(tmp_path: Path) -> Iterator:
    """Starts servers with extra `serve` flags; all stopped after the test."""
    started: list[Server] = []

    def start(*args: str, port: int | None = None, models_dir: Path | None = None) -> Server:
        models = models_dir or (
            tmp_path / "models" if (tmp_path / "models").exists() else models_dir_with_demo(tmp_path)
        )
        server = Server(models, *args, port=port).start()
        started.append(server)
        return server

    yield start
    for s in started:
        s.stop()


@pytest.fixture(scope="session")
def train_json() -> dict:
    return json.loads((EXAMPLES / "train.json").read_text())


def trajectory(train_json: dict, condition: int = 1, index: int = 0) -> list[dict]:
    """The samples of one trajectory of examples/train.json (condition 1 is `b-u`)."""
    return train_json["conditions"][condition]["trajectories"][index]["samples"]
