"""A Ray address where no cluster answers fails at once, in one line that names it and says how
to start one, before ``ray.init`` or anything is written (only 127.0.0.1 is tried)."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import pytest

from cogrun.experiments.ray_backend import (
    ClusterUnreachableError,
    _endpoint,
    check_address,
    run_on_ray,
)
from cogrun.runtime.errors import UserError


def free_port() -> int:
    """A port on 127.0.0.1 where nothing listens (bound, then let go)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_address_forms_that_are_tried():
    assert _endpoint("127.0.0.1:6379") == ("127.0.0.1", 6379)
    assert _endpoint("[::1]:6379") == ("::1", 6379)
    assert _endpoint("ray://127.0.0.1") == ("127.0.0.1", 10001)  # the Ray Client's port
    assert _endpoint("ray://127.0.0.1:10002") == ("127.0.0.1", 10002)
    for resolved_by_ray in ("auto", "local", "localhost"):
        assert _endpoint(resolved_by_ray) is None
    check_address(None)  # a Ray instance started here: nothing to try
    check_address("auto")


def test_an_address_where_nothing_listens_fails_at_once(tmp_path):
    address = f"127.0.0.1:{free_port()}"
    start = time.monotonic()
    with pytest.raises(ClusterUnreachableError, match=rf"no Ray cluster answers at "
                                                      rf"{address} .*`ray start --head`"):
        run_on_ray({"a/seed0": (str(tmp_path / "a" / "seed0"), {})}, tmp_path,
                   address=address, log=None)
    assert time.monotonic() - start < 10
    assert list(tmp_path.iterdir()) == []  # nothing written
    assert issubclass(ClusterUnreachableError, UserError | ConnectionError)


def test_cogrun_compare_with_a_wrong_address_is_one_line_and_exit_2(tmp_path):
    """What a new user tries: no cluster at the address, no Ray log lines, no waiting."""
    address = f"127.0.0.1:{free_port()}"
    out_dir = tmp_path / "compare"
    probe = ("import sys\n"
             "from cogrun.cli import main\n"
             "code = main(sys.argv[1:])\n"
             "ray = sys.modules.get('ray')  # (torchrl imports it where it is installed)\n"
             "print('ray started' if ray and ray.is_initialized() else 'no ray started')\n"
             "sys.exit(code)\n")
    start = time.monotonic()
    out = subprocess.run([sys.executable, "-c", probe, "compare", "--backend", "ray",
                          "--address", address, "--quick", "--out", str(out_dir)],
                         capture_output=True, text=True, timeout=120)
    took = time.monotonic() - start  # (an interpreter's start and imports included)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"cogrun: error: no Ray cluster answers at "
                                                   f"{address} ("), out.stderr
    assert "`ray start --head`" in lines[0]
    assert out.stdout.strip() == "no ray started"
    assert not out_dir.exists()  # no experiment.json, no life folder
    assert took < 60, took
