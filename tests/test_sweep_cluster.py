"""`more sweep --address`: a sweep sent to a Ray cluster that runs apart from the command (started here with
`ray start --head` on loopback, as a user's cluster would be) runs its cell there and writes the same record as
the serial command."""

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from conftest import ROOT
from test_sweep import TINY_EDIT, _cli, _numbers, _sweep_file


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def ray_head(tmp_path, monkeypatch):
    """A Ray head node of 2 CPUs in its own process group (`ray start --head --block`), stopped at the end. Ray
    authenticates clients with a token by default: the head and this process (the client) share one, through
    RAY_AUTH_TOKEN (set for the rest of the test: the sweep's process inherits it), as every node and client of a
    user's cluster would."""
    ray = pytest.importorskip("ray")
    if ray.is_initialized():
        ray.shutdown()  # this process must reach the cluster through --address, not a session left by another test
    monkeypatch.setenv("RAY_AUTH_TOKEN", secrets.token_hex(32))
    temp = Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))  # Ray's socket paths must stay under 108 bytes
    port = _free_port()
    cli = Path(sys.executable).with_name("ray")
    proc = subprocess.Popen([str(cli), "start", "--head", "--block", f"--port={port}", "--num-cpus=2",
                             "--node-ip-address=127.0.0.1", "--include-dashboard=false", "--disable-usage-stats",
                             f"--temp-dir={temp}"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
                            env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"})
    address = f"127.0.0.1:{port}"
    deadline = time.time() + 120
    while time.time() < deadline:  # up when a client can connect
        if proc.poll() is not None:
            pytest.fail(f"ray start exited: {proc.stdout.read()}")
        r = subprocess.run([str(cli), "status", f"--address={address}"], capture_output=True, text=True)
        if r.returncode == 0:
            break
        time.sleep(2)
    else:
        os.killpg(proc.pid, signal.SIGTERM)
        pytest.fail("the Ray head did not come up in 120 s")
    try:
        yield address, temp
    finally:
        if ray.is_initialized():
            ray.shutdown()
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
        shutil.rmtree(temp, ignore_errors=True)


def test_a_sweep_on_an_existing_cluster_records_the_serial_numbers(ray_head, tiny_push_t_ws, tmp_path):
    ws = tiny_push_t_ws
    common = [f"zoo={ws / 'zoo'}", f"data.dataset={ws / 'demos'}", *TINY_EDIT,
              f"output_dir={tmp_path / 'runs'}/{{name}}"]
    f = _sweep_file(tmp_path / "cluster.yaml", [
        {"kind": "apply", "spec": str(Path(ROOT) / "specs/push_t.yaml"), "record": "on_cluster", "overrides": common}])
    rec = tmp_path / "rec"
    address, temp = ray_head
    # from a fresh process, as a user's shell would run it (Ray's client reads its token once per process)
    r = subprocess.run([sys.executable, "-m", "more_framework.cli", "sweep", str(f), "--address", address,
                        "--records", str(rec), "--logs", str(tmp_path / "logs")], cwd=ROOT, capture_output=True,
                       text=True, env={**os.environ, "MORE_PROGRESS": "0"}, timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    recorded = json.loads((rec / "on_cluster.json").read_text())
    # the cell ran in a worker of that cluster (its logs are in the head's folder; this process started no Ray)
    assert list(temp.glob("session_*/logs/worker-*")), "no worker of the cluster ran"
    code, out = _cli("apply", str(Path(ROOT) / "specs/push_t.yaml"), *common[:-1], "name=on_cluster",
                     f"output_dir={tmp_path / 'serial'}", "runtime.threads=1")
    assert code == 0, out
    serial = json.loads((tmp_path / "serial" / "report.json").read_text())
    assert _numbers(serial) == _numbers(recorded["report"])
