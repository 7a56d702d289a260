"""Fault injection (backend/engines/faults.py): TROUPE_FAULTS parsed and refused clearly, each kind doing what it
says on an in-memory channel, and both engines rendering under every kind, with several seeds each, the
fault-free image bit for bit or failing with a clear error, within a bound."""
from __future__ import annotations

import collections
import re

import numpy as np
import pytest

from engine_doubles import tiny_scene
from test_engine import PATTERN, SMALL, UNITS, render_within
from troupe.backend.engines.faults import DELAY_MAX, KILLED_EXIT_CODE, FaultSpecError, Faults
from troupe.backend.engines.local import LocalEngine
from troupe.backend.frame.master import RenderCancelled, RenderFailed
from troupe.protocol import Message, MessageType, WireError, decode, encode

M = MessageType
SEEDS = (0, 1, 2)
# High enough that every seed meets its kind several times in a frame of 36 units and about 150 messages.
KINDS = {"drop": "drop:0.03", "duplicate": "duplicate:0.1", "corrupt": "corrupt:0.03", "delay": "delay:0.1",
         "kill": "kill:0.04"}
# A lost control message costs the actor that waits on it (taken as hung after the silence floor); a lost RAY or
# TILE costs the master's grace period before it hands the unit out again. A frame without faults takes a second.
SILENCE_FLOOR = 2.0
BOUND = 60.0


# --- TROUPE_FAULTS and TROUPE_FAULTS_SEED -----------------------------------------------------------------------

def test_a_list_of_kinds_and_probabilities_is_parsed_in_its_order():
    faults = Faults.from_environment({"TROUPE_FAULTS": " drop:0.01, delay:0.2,kill:1e-3 ", "TROUPE_FAULTS_SEED": "7"})
    assert faults.rates == (("drop", 0.01), ("delay", 0.2), ("kill", 0.001)) and faults.seed == 7
    assert str(faults) == "drop:0.01, delay:0.2, kill:0.001 (seed 7)"
    assert faults.rate("corrupt") == 0.0
    assert Faults.from_environment({"TROUPE_FAULTS": "corrupt:1"}).seed == 0
    for unset in ({}, {"TROUPE_FAULTS": ""}, {"TROUPE_FAULTS": "  ", "TROUPE_FAULTS_SEED": "3"}):
        assert Faults.from_environment(unset) is None


@pytest.mark.parametrize("value, item, why", [
    ("drop", "drop", "not kind:probability"),
    ("drop:0.1,", "", "not kind:probability"),
    ("lose:0.1", "lose:0.1", "unknown kind 'lose'; the kinds are drop, duplicate, corrupt, delay, kill"),
    ("drop:often", "drop:often", "'often' is not a number from 0 to 1"),
    ("drop:", "drop:", "'' is not a number from 0 to 1"),
    ("delay:1.5", "delay:1.5", "'1.5' is not a number from 0 to 1"),
    ("kill:-0.1", "kill:-0.1", "'-0.1' is not a number from 0 to 1"),
    ("corrupt:nan", "corrupt:nan", "'nan' is not a number from 0 to 1"),
    ("drop:0.1,delay:0.1,drop:0.2", "drop:0.2", "drop is given twice"),
])
def test_a_bad_item_is_refused_naming_the_variable_and_the_item(value, item, why):
    with pytest.raises(FaultSpecError) as caught:
        Faults.from_environment({"TROUPE_FAULTS": value})
    assert str(caught.value).startswith(f"TROUPE_FAULTS: bad item {item!r} in {value!r}: ")
    assert why in str(caught.value)


def test_message_faults_that_add_up_to_more_than_one_and_a_bad_seed_are_refused():
    with pytest.raises(FaultSpecError, match=r"TROUPE_FAULTS: the probabilities of .* add up to 1\.1"):
        Faults.from_environment({"TROUPE_FAULTS": "drop:0.6,delay:0.5,kill:1"})
    assert Faults.parse("drop:0.5,delay:0.5,kill:1") is not None  # kill is per unit, not per message
    with pytest.raises(FaultSpecError, match="TROUPE_FAULTS_SEED: 'x' is not an integer"):
        Faults.from_environment({"TROUPE_FAULTS": "drop:0.1", "TROUPE_FAULTS_SEED": "x"})


def test_an_engine_refuses_bad_faults_before_it_starts_anything(monkeypatch):
    monkeypatch.setenv("TROUPE_FAULTS", "drop:2")
    engine = LocalEngine(actors=1, tracer=PATTERN)
    with pytest.raises(FaultSpecError, match="TROUPE_FAULTS: bad item 'drop:2'"):
        engine.start()
    assert engine.pids == []


def test_the_command_reports_bad_faults_as_a_usage_error(monkeypatch, tmp_path, capsys):
    from troupe.backend.cli import EXIT_USAGE, main

    monkeypatch.setenv("TROUPE_FAULTS", "drop:0.1,melt:0.1")
    assert main(["render", "cornell", "-o", str(tmp_path / "out.exr")]) == EXIT_USAGE
    assert "troupe: error: TROUPE_FAULTS: bad item 'melt:0.1'" in capsys.readouterr().err
    assert not (tmp_path / "out.exr").exists()


def test_the_faults_are_announced_on_stderr_once_per_engine_start(monkeypatch, capfd):
    monkeypatch.setenv("TROUPE_FAULTS", "duplicate:0.05,delay:0.01")
    monkeypatch.setenv("TROUPE_FAULTS_SEED", "5")
    with LocalEngine(actors=1, tracer=PATTERN) as engine:
        engine.start()
        engine.render(tiny_scene(), SMALL, **UNITS)
    out, err = capfd.readouterr()
    assert err.count("faults injected: duplicate:0.05, delay:0.01 (seed 5)\n") == 1
    assert "faults injected" not in out
    monkeypatch.delenv("TROUPE_FAULTS")
    with LocalEngine(actors=1, tracer=PATTERN) as engine:
        engine.start()
    assert "faults injected" not in capfd.readouterr().err


# --- each kind on an in-memory channel --------------------------------------------------------------------------

class Recorder:
    def __init__(self):
        self.sent: list[bytes] = []

    def send_bytes(self, data: bytes) -> None:
        self.sent.append(data)


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def messages(n: int, type: MessageType = M.RAY) -> list[bytes]:
    return [encode(Message(type, "actor-0", [i, 0, 0, 0, 8, 8, 0, 1], seq=i + 1)) for i in range(n)]


def send_through(spec: str, data: list[bytes], seed: int = 0, receiver: str = "actor-1", **endpoint):
    recorder = Recorder()
    endpoint = Faults.parse(spec, seed).endpoint("actor-0", **endpoint)
    channel = endpoint.wrap({receiver: recorder})[receiver]
    for d in data:
        channel.send_bytes(d)
    return recorder.sent, endpoint


def test_each_message_fault_happens_at_its_rate_and_one_at_a_time():
    n = 20_000
    data = messages(n)
    sent, _ = send_through("drop:0.1,duplicate:0.1,corrupt:0.1", data)
    original = set(data)
    copies = collections.Counter(d for d in sent if d in original)
    corrupt = [d for d in sent if d not in original]
    lost = sum(1 for d in data if copies[d] == 0)  # dropped, or only a corrupt copy arrived
    doubled = sum(1 for d in data if copies[d] == 2)
    assert max(copies.values()) == 2
    for observed, rate in ((lost - len(corrupt), 0.1), (doubled, 0.1), (len(corrupt), 0.1)):
        assert abs(observed - rate * n) < 5 * (rate * (1 - rate) * n) ** 0.5  # five binomial standard deviations
    # One fault at most per message: a corrupt copy stands in for its message, never beside an intact one.
    assert len(sent) == (n - lost) + doubled + len(corrupt)
    for d in corrupt:
        with pytest.raises(WireError):
            decode(d)  # the receiver's checksum catches every flipped bit


def test_faults_are_deterministic_for_a_seed_and_differ_between_links_and_seeds():
    data = messages(2000)
    first, _ = send_through("drop:0.2,duplicate:0.2,corrupt:0.2", data, seed=3)
    again, _ = send_through("drop:0.2,duplicate:0.2,corrupt:0.2", data, seed=3)
    other_seed, _ = send_through("drop:0.2,duplicate:0.2,corrupt:0.2", data, seed=4)
    other_link, _ = send_through("drop:0.2,duplicate:0.2,corrupt:0.2", data, seed=3, receiver="master")
    assert first == again and first != other_seed and first != other_link


def test_a_delayed_message_leaves_once_due_and_later_ones_may_overtake_it():
    clock = Clock()
    data = messages(400)
    sent, endpoint = send_through("delay:0.5", data, clock=clock)
    held = [d for d in data if d not in sent]
    assert 150 < len(held) < 250 and sent == [d for d in data if d not in held]  # the others, in their order
    inbox_waits = []

    def inbox(timeout):
        inbox_waits.append(timeout)
        return None

    inbox = endpoint.inbox(inbox)
    inbox(10.0)
    assert inbox_waits[-1] <= DELAY_MAX  # the inbox wakes up in time to send what is due
    clock.now = DELAY_MAX / 2
    inbox(10.0)
    halfway = len(sent)
    clock.now = DELAY_MAX
    inbox(10.0)
    assert len(data) - len(held) < halfway < len(sent) == len(data) and sorted(sent) == sorted(data)
    assert inbox_waits[-1] == 10.0  # nothing left to wait for


def test_kill_ends_the_process_only_when_an_actor_is_about_to_send_a_tile():
    exits = []
    sent, _ = send_through("kill:0.05", messages(300, M.RAY) + messages(300, M.TILE), exit=exits.append)
    assert 5 < len(exits) < 30 and set(exits) == {KILLED_EXIT_CODE}
    assert len(sent) == 600  # the test's exit returns, so every message went on
    exits.clear()
    send_through("kill:1", messages(300, M.RAY), exit=exits.append)
    assert exits == []  # no TILE, no death
    send_through("kill:1", messages(1, M.TILE), exit=exits.append)
    assert exits == [KILLED_EXIT_CODE]


# --- both engines under faults ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def fault_free():
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("TROUPE_FAULTS", raising=False)
        with LocalEngine(actors=3, tracer=PATTERN) as engine:
            return engine.render(tiny_scene(), SMALL, **UNITS)


def waiting_for(master) -> str:
    """What a master in the middle of a frame still waits for."""
    if master is None:
        return "no frame"
    waited = {"loading": ("HELLO", master.ready), "tracing": ("TERMINATE_REQUEST", master.asked),
              "stats": ("STATS", master.stats)}.get(master.phase)
    missing = f", {len(master.rasterizer.missing())} units missing" if master.phase == "tracing" else ""
    if waited is None:
        return f"phase {master.phase}"
    return (f"phase {master.phase}, no {waited[0]} from {sorted(set(master.live) - set(waited[1]))} of the live "
            f"{master.live}{missing}")


def render_within_bound(engine):
    """The faulty render's result or RenderFailed; a render still running after BOUND seconds fails the test with
    what the master was waiting for (a hang), and is stopped."""
    try:
        return render_within(BOUND, engine, tiny_scene(), SMALL, describe=lambda e: waiting_for(e._master),
                             **UNITS)
    except RenderFailed as err:
        return err


def check_outcome(kind: str, seed: int, outcome, reference) -> None:
    """A faulty render gives the fault-free image, or a RenderFailed that says what failed."""
    where = f"{KINDS[kind]}, seed {seed}"
    if isinstance(outcome, BaseException):
        assert isinstance(outcome, RenderFailed) and not isinstance(outcome, RenderCancelled), \
            f"{where}: {type(outcome).__name__}: {outcome}"
        assert str(outcome).startswith("frame 0 failed: ") and re.search(r"actor-\d|work unit", str(outcome)), \
            f"{where}: a failure that does not say what failed: {outcome}"
        return
    assert np.array_equal(outcome.image, reference.image), f"{where}: the image differs from the fault-free one"
    for buffer in ("even", "odd", "albedo", "normal"):
        assert np.array_equal(getattr(outcome, buffer), getattr(reference, buffer)), f"{where}: {buffer} differs"


def faults_showed(kind: str, outcomes: list) -> bool:
    """Whether the faults of `kind` visibly happened in at least one of the renders."""
    if kind == "delay":
        return True  # a late message leaves no trace in a result; the in-memory test shows that they are late
    if kind == "duplicate":
        return any(not isinstance(o, BaseException) and o.duplicates for o in outcomes)
    if kind == "kill":
        return any(isinstance(o, BaseException) or o.lost for o in outcomes)
    return any(isinstance(o, BaseException) or o.reissued or o.lost for o in outcomes)


@pytest.mark.slow
@pytest.mark.parametrize("kind", list(KINDS))
def test_the_local_engine_under_faults_gives_the_fault_free_image_or_a_clear_error(kind, monkeypatch,
                                                                                     fault_free):
    monkeypatch.setenv("TROUPE_FAULTS", KINDS[kind])
    outcomes = []
    for seed in SEEDS:
        monkeypatch.setenv("TROUPE_FAULTS_SEED", str(seed))
        with LocalEngine(actors=3, tracer=PATTERN, silence_floor=SILENCE_FLOOR) as engine:
            outcome = render_within_bound(engine)
        check_outcome(kind, seed, outcome, fault_free)
        outcomes.append(outcome)
    assert faults_showed(kind, outcomes), f"{KINDS[kind]} left no trace in seeds {SEEDS}"
    assert any(not isinstance(o, BaseException) for o in outcomes), "no render survived the faults"


@pytest.fixture(scope="module")
def ray_session():
    ray = pytest.importorskip("ray", reason="the Ray engine needs the cluster extra: pip install 'troupe[cluster]'")
    from test_ray_engine import DOUBLES_ENV

    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING", log_to_driver=False,
             object_store_memory=100 * 2**20, runtime_env=DOUBLES_ENV)
    try:
        yield
    finally:
        ray.shutdown()


@pytest.mark.slow
@pytest.mark.parametrize("kind", list(KINDS))
def test_the_ray_engine_under_faults_gives_the_fault_free_image_or_a_clear_error(kind, monkeypatch, ray_session,
                                                                                   fault_free):
    from troupe.backend.engines.ray import RayEngine

    monkeypatch.setenv("TROUPE_FAULTS", KINDS[kind])
    outcomes = []
    for seed in SEEDS[:2]:
        monkeypatch.setenv("TROUPE_FAULTS_SEED", str(seed))
        # A short heartbeat makes the master look at its actors twice a second, not every 3 s.
        with RayEngine(actors=3, tracer=PATTERN, heartbeat_timeout=5.0, silence_floor=SILENCE_FLOOR) as engine:
            outcome = render_within_bound(engine)
        check_outcome(kind, seed, outcome, fault_free)
        outcomes.append(outcome)
    assert faults_showed(kind, outcomes), f"{KINDS[kind]} left no trace in seeds {SEEDS[:2]}"
