"""The restart test of the action service (issue: "a restart test where a dead service's leftovers
are detected and cleaned"), in a module of its own: every live `internvla serve` sweeps dead
iceoryx2 nodes once a second, so while test_service.py's shared server runs, it, not the restarted
server, would clean the killed server's leftovers first, and who cleaned would be a race."""

from __future__ import annotations

import numpy as np
import pytest

from _service import Serve, dead_nodes, unique_name
from _support import REPO

BUNDLE = REPO / "tests" / "fixtures" / "policy" / "tiny_a15_f32"


def test_restart_cleans_a_dead_services_leftovers(internvla):
    name = unique_name("restart")
    first = Serve(name, "--bundle", str(BUNDLE), "--transport-only")
    client = internvla.ServiceClient(name, timeout_ms=1000)
    client.infer({"image": np.zeros((4, 4, 3), np.uint8)}, [0.0] * 7, "t")
    first.kill()  # SIGKILL: no cleanup of its own
    assert dead_nodes(name) == [f"internvla-serve:{name}"]
    with pytest.raises(internvla.ServiceError):  # a timeout, or "stopped before it replied"
        client.infer({"image": np.zeros((4, 4, 3), np.uint8)}, [0.0] * 7, "t")
    second = Serve(name, "--bundle", str(BUNDLE), "--transport-only")
    try:
        assert dead_nodes(name) == []
        fresh = internvla.ServiceClient(name, timeout_ms=5000)
        assert fresh.infer({"image": np.zeros((4, 4, 3), np.uint8)}, [0.0] * 7, "t").header["transport_only"]
    finally:
        rc, err = second.stop()
    assert rc == 0, err
    assert "cleaned the leftovers" in err and "stopped" in err
