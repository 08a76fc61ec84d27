"""Helpers of the service tests: the `internvla` CLI binary, a running `internvla serve` with a
unique name per test, and cleanup of what it leaves in /dev/shm and /tmp/iceoryx2."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from _support import REPO


def cli() -> Path:
    """The CLI `cargo test --workspace` built (INTERNVLA_BIN overrides)."""
    path = Path(os.environ.get("INTERNVLA_BIN", REPO / "target" / "debug" / "internvla"))
    if not path.is_file():
        pytest.fail(f"the internvla CLI is not built at {path}: run cargo build -p internvla-cli or set INTERNVLA_BIN")
    return path


def unique_name(test: str) -> str:
    """A service name no other test (or parallel run) uses."""
    return f"internvla-pytest/{os.getpid()}/{test}/{uuid.uuid4().hex[:8]}"


class Serve:
    """`internvla serve ... --name NAME` in the background, up once it printed `ready`."""

    def __init__(self, name: str, *args: str, timeout: float = 120.0):
        self.name = name
        self.proc = subprocess.Popen(
            [str(cli()), "serve", "--name", name, *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
        )
        deadline = time.monotonic() + timeout
        line = ""
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if line.startswith("ready"):
                self.ready_line = line
                return
            if self.proc.poll() is not None:
                break
        err = self.proc.stderr.read() if self.proc.poll() is not None else ""
        self.kill()
        raise RuntimeError(f"internvla serve did not come up: {line!r} {err}")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)

    def stop(self) -> tuple[int, str]:
        """SIGTERM, as a supervisor would; returns (exit status, stderr)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            rc = self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait(10)
        return rc, self.proc.stderr.read()

    def __enter__(self) -> "Serve":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def run_python(code: str, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """`code` in a fresh interpreter of this venv (separate processes, as robots are)."""
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


DEAD_NODES = r"""
import json, sys, iceoryx2 as iox2
iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
found = []
for state in iox2.Node.list(iox2.ServiceType.Ipc, iox2.config.global_config()):
    if isinstance(state, iox2.NodeState.Dead) and state._0.details is not None:
        node = state._0.details.name.as_str()
        if node.endswith(":" + sys.argv[1]):
            found.append(node)
print(json.dumps(sorted(found)))
"""


def dead_nodes(service_name: str) -> list[str]:
    """Names of the dead iceoryx2 nodes (process gone, resources left) that used `service_name`.
    Listed from a separate process: iceoryx2 tells a live node by the file lock its process holds,
    and POSIX record locks are invisible to the process that holds them, so from this process its
    own live nodes (a test's ServiceClient) would look dead."""
    r = run_python(DEAD_NODES, service_name, timeout=60)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def clean_dead_iceoryx2_nodes() -> None:
    """Removes what killed processes left (tests that SIGKILL a server or a client)."""
    import iceoryx2 as iox2

    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    node.try_cleanup_dead_nodes()
