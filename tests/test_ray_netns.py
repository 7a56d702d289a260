"""A real multi-host run of the Ray engine: three hosts made of Linux network namespaces joined by a bridge, a Ray
head in one, workers in the two others (`ray start`, as on a real cluster), and the master in the head's namespace,
connecting once as a Ray Client (ray://) and once by joining the cluster ("auto"). The image must be the local
engine's, bit for bit.

The namespaces, the bridge and every address (10.77.0.0/24) exist only inside namespaces this test creates; the
test removes them, and ends every process inside them by its id, also when it fails. Needs root (CAP_NET_ADMIN);
skipped with the reason when `ip netns add` is not permitted.
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray", reason="the Ray engine needs the cluster extra: pip install 'troupe[cluster]'")

from troupe.backend.engines.local import LocalEngine  # noqa: E402
from troupe.backend.render.work import RenderSettings  # noqa: E402

# Network namespaces need root: the one place where the README's set-up cannot help, so the one allowed skip.
pytestmark = [pytest.mark.slow, pytest.mark.may_skip]

BIN = Path(sys.executable).parent
SETTINGS = RenderSettings(64, 64, spp=8, max_depth=6, seed=11)
UNITS = {"tile": 16, "samples_per_unit": 2}
TAG = f"tr{os.getpid() % 100000}"  # unique per run: namespaces are machine-wide
SWITCH = f"{TAG}-sw"
HOSTS = [(f"{TAG}-h{i}", f"10.77.0.{i + 1}") for i in range(3)]  # host 0 is the head
HEAD_IP = HOSTS[0][1]

# Waits until all three hosts are in the cluster and each has run a task (its worker pool and runtime-env agent
# work), so that the renders below do not race the hosts' start-up on loaded cores.
READY_SCRIPT = textwrap.dedent("""
    import sys, time
    import ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    ray.init(address=sys.argv[1])
    deadline = time.monotonic() + 120
    while len([n for n in ray.nodes() if n["Alive"]]) < 3 and time.monotonic() < deadline:
        time.sleep(0.5)
    nodes = [n["NodeID"] for n in ray.nodes() if n["Alive"]]
    where = ray.get([ray.remote(lambda: ray.util.get_node_ip_address()).options(
        num_cpus=0, scheduling_strategy=NodeAffinitySchedulingStrategy(n, soft=False)).remote() for n in nodes])
    print(sorted(where))
""")

MASTER_SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    from troupe.backend.engines.ray import RayEngine
    from troupe.backend.scene.usd_loader import load_usd
    from troupe.backend.render.work import RenderSettings
    from troupe.scenes.catalog import scene_path

    address, out = sys.argv[1], sys.argv[2]
    settings = RenderSettings(**json.loads(sys.argv[3]))
    with RayEngine(address) as engine:
        result = engine.render(load_usd(scene_path("cornell")), settings, **json.loads(sys.argv[4]))
        ips = sorted(info["ip"] for info in engine.placement().values())
    np.save(out + ".npy", result.image)
    with open(out + ".json", "w") as f:
        json.dump({"ips": ips, "actors": result.actors, "lost": result.lost}, f)
""")


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


def netns_exec(ns: str, *command: str, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", "netns", "exec", ns, *command], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


def _pids_in(namespaces: list[str]) -> list[int]:
    return [int(p) for ns in namespaces for p in ip("netns", "pids", ns, check=False).stdout.split()]


def _teardown(namespaces: list[str]) -> None:
    """End every process inside the namespaces (all of them started by this test: ray start's daemons and their
    workers), by id, then remove the namespaces."""
    for sig, grace in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        for pid in _pids_in(namespaces):
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace
        while _pids_in(namespaces) and time.monotonic() < deadline:
            time.sleep(0.1)
    for ns in namespaces:
        ip("netns", "del", ns, check=False)


@pytest.fixture
def hosts():
    if shutil.which("ip") is None:
        pytest.fail("iproute2's `ip` is not installed (scripts/test.sh installs it as root)")
    probe = ip("netns", "add", f"{TAG}-probe", check=False)
    if probe.returncode != 0:
        pytest.skip(f"cannot create network namespaces here (`ip netns add` says: {probe.stderr.strip()})")
    ip("netns", "del", f"{TAG}-probe", check=False)
    made = []
    temp = Path(tempfile.mkdtemp(prefix=f"{TAG}-"))  # short: Ray's unix sockets live below it
    try:
        ip("netns", "add", SWITCH)
        made.append(SWITCH)
        ip("-n", SWITCH, "link", "add", "br0", "type", "bridge")
        ip("-n", SWITCH, "link", "set", "br0", "up")
        for i, (ns, address) in enumerate(HOSTS):
            ip("netns", "add", ns)
            made.append(ns)
            # Both ends are created inside the namespaces: nothing is added to this machine's own network.
            ip("link", "add", "eth0", "netns", ns, "type", "veth", "peer", "name", f"port{i}", "netns", SWITCH)
            ip("-n", SWITCH, "link", "set", f"port{i}", "master", "br0", "up")
            ip("-n", ns, "addr", "add", f"{address}/24", "dev", "eth0")
            ip("-n", ns, "link", "set", "eth0", "up")
            ip("-n", ns, "link", "set", "lo", "up")
            # A default route onto the bridge, so that finding "this host's address" (a UDP connect towards a
            # public address, which sends nothing) answers 10.77.0.x; the bridge leads nowhere else.
            ip("-n", ns, "route", "add", "default", "dev", "eth0")
        # Ray 2.60's token authentication, as on a real cluster: every host and the master share one token.
        ray_env = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(32)}
        # The README's low-idle settings, so that the set-up it gives is the one tested.
        host_env = {**ray_env, "RAY_num_workers_soft_limit": "0"}
        common = ["--num-cpus=1", "--disable-usage-stats", "--include-log-monitor=false",
                  f"--object-store-memory={100 * 2**20}"]
        started = netns_exec(HOSTS[0][0], str(BIN / "ray"), "start", "--head", f"--node-ip-address={HEAD_IP}",
                             "--port=6379", "--ray-client-server-port=10001", "--include-dashboard=false",
                             f"--temp-dir={temp / 'h0'}", *common, env=host_env)
        assert started.returncode == 0, f"ray start --head failed:\n{started.stdout}\n{started.stderr}"
        for i, (ns, address) in enumerate(HOSTS[1:], start=1):
            joined = netns_exec(ns, str(BIN / "ray"), "start", f"--address={HEAD_IP}:6379",
                                f"--node-ip-address={address}", f"--temp-dir={temp / f'h{i}'}", *common, env=host_env)
            assert joined.returncode == 0, f"ray start on {address} failed:\n{joined.stdout}\n{joined.stderr}"
        yield temp, ray_env
    finally:
        _teardown(made)
        shutil.rmtree(temp, ignore_errors=True)
    assert not [ns for ns in made if ns in ip("netns", "list", check=False).stdout], "namespaces left behind"


def test_three_hosts_in_network_namespaces_render_the_local_engine_image(hosts, tmp_path):
    temp, ray_env = hosts
    from troupe.backend.scene.usd_loader import load_usd
    from troupe.scenes.catalog import scene_path

    with LocalEngine(actors=2) as engine:
        expected = engine.render(load_usd(scene_path("cornell")), SETTINGS, **UNITS).image
    ready = tmp_path / "ready.py"
    ready.write_text(READY_SCRIPT)
    up = netns_exec(HOSTS[0][0], sys.executable, str(ready), f"{HEAD_IP}:6379", env=ray_env, timeout=180)
    assert up.returncode == 0 and str(sorted(a for _, a in HOSTS)) in up.stdout, \
        f"the cluster did not come up:\n{up.stdout[-2000:]}\n{up.stderr[-2000:]}"
    script = tmp_path / "master.py"
    script.write_text(MASTER_SCRIPT)
    settings = json.dumps({"width": SETTINGS.width, "height": SETTINGS.height, "spp": SETTINGS.spp,
                           "max_depth": SETTINGS.max_depth, "seed": SETTINGS.seed})
    # As a Ray Client through the head's client server, then joining the cluster ("auto" reads RAY_ADDRESS).
    for address, env in ((f"ray://{HEAD_IP}:10001", ray_env), ("auto", {**ray_env, "RAY_ADDRESS": f"{HEAD_IP}:6379"})):
        out = str(tmp_path / address.split(":")[0])
        run = netns_exec(HOSTS[0][0], sys.executable, str(script), address, out, settings, json.dumps(UNITS),
                         env=env, timeout=300)
        client_logs = "".join(f"\n{log}:\n{log.read_text()[-2000:]}"
                              for log in temp.glob("h0/session_*/logs/ray_client_server*.err"))
        assert run.returncode == 0, \
            f"the master ({address}) failed:\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}{client_logs}"
        report = json.loads(Path(out + ".json").read_text())
        assert report["ips"] == [host_ip for _, host_ip in HOSTS] and report["actors"] == 3 and not report["lost"]
        assert np.array_equal(np.load(out + ".npy"), expected), f"the image rendered through {address} differs"
