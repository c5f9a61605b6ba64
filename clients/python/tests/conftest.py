"""A real offdyn-server on loopback with the repository's default model.

The server binary is ``$OFFDYN_SERVER_BIN`` (set by scripts/test.sh), else the workspace's
``target/release`` or ``target/debug`` build.
"""

import os
import socket
import subprocess
import time
import urllib.request

import pytest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".."))
DEFAULT_BUNDLE = os.path.join(ROOT, "models", "bundles", "default")
TOKEN = "python-client-test-token"


def _server_bin():
    env = os.environ.get("OFFDYN_SERVER_BIN")
    if env:
        return env
    for profile in ("release", "debug"):
        p = os.path.join(ROOT, "target", profile, "offdyn-server")
        if os.path.isfile(p):
            return p
    pytest.fail("no offdyn-server binary: set OFFDYN_SERVER_BIN or cargo build -p offdyn-server")


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(tmp_path_factory, extra):
    port, mport = _free_port(), _free_port()
    log = tmp_path_factory.mktemp("server") / "server.log"
    f = open(log, "w")
    proc = subprocess.Popen(
        [
            _server_bin(),
            "--model", f"default={DEFAULT_BUNDLE}",
            "--listen", f"127.0.0.1:{port}",
            "--metrics-listen", f"127.0.0.1:{mport}",
            "--log", "warn",
            *extra,
        ],
        stdout=f,
        stderr=subprocess.STDOUT,
    )
    deadline = time.time() + 120
    while True:
        if proc.poll() is not None:
            pytest.fail(f"offdyn-server exited ({proc.returncode}): {log.read_text()}")
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{mport}/ready", timeout=1) as r:
                if r.status == 200:
                    break
        except OSError:
            pass
        if time.time() > deadline:
            proc.kill()
            pytest.fail(f"offdyn-server not ready in 120 s: {log.read_text()}")
        time.sleep(0.2)
    return proc, f"127.0.0.1:{port}", f


def _stop(proc, f):
    proc.terminate()
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
    f.close()


@pytest.fixture(scope="session")
def address(tmp_path_factory):
    """Address of a server with the default model under the name ``default``."""
    proc, addr, f = _start(tmp_path_factory, [])
    yield addr
    _stop(proc, f)


@pytest.fixture(scope="session")
def token_address(tmp_path_factory):
    """Address of a server that requires the bearer token ``TOKEN``."""
    proc, addr, f = _start(tmp_path_factory, ["--auth-token", TOKEN])
    yield addr
    _stop(proc, f)
