"""Missions over a lossy link (issue #6): uploads and downloads get through, and never half a mission.

Black-box, real time (the protocol's timeouts are on vehicle time; lockstep would run them faster than
the wall-clock retries of the client): the autopilot sends to a :class:`gcs_tools.sitl.udp_proxy.UdpProxy`
(``--api-port``), which drops 20 % of the datagrams each way, duplicates and reorders some, and
forwards to the client. After every attempt, failed or not, the mission is downloaded over the same
proxy made clean and must be exactly the previous mission or the new one.

Why whole-upload retries are allowed: at 20 % loss each way a request/item round trip is lost 36 % of
the time; the autopilot gives an upload 5 re-requests (MAVLink spec), so about 0.36^6 = 0.2 % of the
items end their upload (OPERATION_CANCELLED) whatever the client does. A ground station then uploads
again; the test allows 3 attempts and checks each one's outcome.
"""

from __future__ import annotations

import random
import socket
import threading
import time

import pytest
from mavlink_helpers import wait_until, wait_vehicle_time

from gcs_tools.client import MavlinkClientError, PlanItem, VehicleLink, connect, paper_mission_items
from gcs_tools.sitl.udp_proxy import Impairment, UdpProxy

CLEAN = Impairment()
LOSSY = Impairment(loss=0.2, duplicate=0.05, reorder=0.05)
UPLOAD_ATTEMPTS = 3  # whole uploads per mission (see the module docstring)
CLIENT_RETRIES = 10  # per protocol step; 0.36^11 ~ 1e-5 per step at 20 % loss each way
# Before a download (and between timed uploads): nothing of the step before still on its way. Reordered
# datagrams wait in the proxy up to 30 ms; then a telemetry message sent later than they (SETTLE_VEHICLE_S of
# vehicle time) has arrived, so the autopilot read and the client heard all of the step before.
SETTLE_VEHICLE_S = 0.1
SETTLE_TIMEOUT_S = 5.0
MISSIONS_PER_SEED = 3


def missions(rng: random.Random, count: int) -> list[list[PlanItem]]:
    """``count`` different missions: 2..9 of the paper's waypoints, raised by a random 0.1..3 m."""
    out = []
    base = paper_mission_items()
    for _ in range(count):
        n = rng.randint(2, len(base))
        lift_m = round(rng.uniform(0.1, 3.0), 2)
        out.append([PlanItem.waypoint(p.x, p.y, p.z + lift_m, yaw_deg=p.p4) for p in base[:n]])
    return out


def same(a: list[PlanItem], b: list[PlanItem]) -> bool:
    return len(a) == len(b) and all(x.same_as(y.quantized()) for x, y in zip(a, b))


def test_the_proxy_loses_duplicates_and_reorders_about_as_asked():
    # GIVEN a proxy losing 20 %, duplicating 10 % and reordering 10 % towards the client, seeded
    n = 2000
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as autopilot:
        client.bind(("127.0.0.1", 0))
        client.settimeout(0.5)
        impairment = Impairment(loss=0.2, duplicate=0.1, reorder=0.1)
        got: list[int] = []

        def read() -> None:  # at once: a loopback socket buffer holds only a few hundred datagrams
            try:
                while True:
                    got.append(int.from_bytes(client.recv(16), "little"))
            except TimeoutError:
                pass

        reader = threading.Thread(target=read)
        with UdpProxy(client_port=client.getsockname()[1], to_client=impairment, seed=3) as proxy:
            reader.start()
            # WHEN the "autopilot" sends n numbered datagrams (paced, for the same reason)
            for k in range(n):
                autopilot.sendto(k.to_bytes(4, "little"), ("127.0.0.1", proxy.vehicle_port))
                if k % 20 == 0:
                    time.sleep(0.002)  # not a wait: the sender's pace (see read())
            reader.join(10.0)
            stats = proxy.stats()["to_client"]
    # THEN about 20 % are lost, the duplicates arrive twice, some arrive after later ones
    assert stats["received"] == n
    assert 0.15 * n < stats["lost"] < 0.25 * n
    assert len(got) == stats["forwarded"] == n - stats["lost"] + stats["duplicated"]
    assert len(got) - len(set(got)) == stats["duplicated"] > 0
    assert sum(1 for a, b in zip(got, got[1:]) if b < a) > 0.02 * n  # overtaken by later datagrams


@pytest.fixture(scope="module")
def proxied_vehicle(module_emulator_factory):
    """One real-time emulator on the ground for the module, its API link through a proxy; (proxy, link)."""
    with UdpProxy(seed=0) as proxy:
        vehicle = module_emulator_factory(lockstep=False, fcu_args=("--api-port", str(proxy.vehicle_port)))
        with connect(proxy.client_url, system_id=vehicle.system_id, timeout_s=15.0) as link:
            yield proxy, link


@pytest.fixture
def proxied(proxied_vehicle):
    """The module's emulator as a test's own: a clean link with nothing of the test before on its way, no
    mission stored, the proxy's first loss pattern; yields (proxy, link)."""
    proxy, link = proxied_vehicle
    proxy.set_impairments(to_client=CLEAN, to_vehicle=CLEAN)
    settle(proxy, link)
    link.clear_mission()
    proxy.reseed(0)
    return proxy, link


def stats_since(proxy: UdpProxy, before: dict[str, dict[str, int]]) -> dict[str, dict[str, int]]:
    """The proxy's counters since ``before`` (an earlier ``proxy.stats()``)."""
    return {d: {k: v - before[d][k] for k, v in counts.items()} for d, counts in proxy.stats().items()}


def held_back(proxy: UdpProxy) -> int:
    """Datagrams the proxy holds back now (reordered), from its counters: each one received is lost, dropped
    from a full queue, sent on (or failed to be), or held; a duplicate counts once more."""
    return sum(d["received"] - d["lost"] + d["duplicated"] - d["queue_dropped"] - d["forwarded"] - d["send_errors"]
               - d["no_peer"] for d in proxy.stats().values())


def settle(proxy: UdpProxy, link: VehicleLink) -> None:
    """Until what the step before sent has arrived: the proxy holds nothing back, and the vehicle's clock
    (in telemetry, which follows those datagrams) advanced SETTLE_VEHICLE_S after that."""
    wait_until(link, lambda: held_back(proxy) == 0, SETTLE_TIMEOUT_S, "the proxy's reordered datagrams sent on")
    wait_vehicle_time(link, SETTLE_VEHICLE_S, SETTLE_TIMEOUT_S)


def clean_download(proxy: UdpProxy, link: VehicleLink) -> list[PlanItem]:
    proxy.set_impairments(to_client=CLEAN, to_vehicle=CLEAN)
    settle(proxy, link)
    try:
        return link.download_mission()
    finally:
        proxy.set_impairments(to_client=LOSSY, to_vehicle=LOSSY)


# One loss pattern in the default run, two more in the slow one (./run test-all): 12 s of the default run's ~10 min.
@pytest.mark.parametrize("seed", [1, pytest.param(2, marks=pytest.mark.slow), pytest.param(3, marks=pytest.mark.slow)])
def test_missions_through_20_percent_loss_are_whole_or_not_at_all(proxied, seed):
    proxy, link = proxied
    proxy.reseed(seed)  # this run's loss pattern
    before = proxy.stats()
    stored: list[PlanItem] = []  # (the fixture cleared the mission)
    attempts = 0
    for mission in missions(random.Random(seed), MISSIONS_PER_SEED):
        proxy.set_impairments(to_client=LOSSY, to_vehicle=LOSSY)
        for _ in range(UPLOAD_ATTEMPTS):
            attempts += 1
            try:
                link.upload_mission(mission, retries=CLIENT_RETRIES, timeout_s=60.0)
                uploaded = True
            except MavlinkClientError as exc:
                print(f"seed {seed}: upload attempt failed ({exc}); checking, then again")
                uploaded = False
            # THEN (failed or not) the autopilot holds the previous mission or the new one, never a mix
            now = clean_download(proxy, link)
            assert same(now, mission) or same(now, stored), (f"partial/corrupt mission: {len(now)} items, "
                                                            f"previous {len(stored)}, new {len(mission)}")
            if same(now, mission):
                stored = mission
            assert not uploaded or stored is mission, "upload reported done but the new mission is not stored"
            if uploaded:
                break
        assert stored is mission, f"not uploaded in {UPLOAD_ATTEMPTS} attempts"
        # AND the download through the lossy link gets the whole mission
        settle(proxy, link)
        assert same(link.download_mission(retries=CLIENT_RETRIES), mission)
    stats = stats_since(proxy, before)
    print(f"seed {seed}: {attempts} upload attempts for {MISSIONS_PER_SEED} missions; proxy {stats}")
    assert stats["to_vehicle"]["lost"] > 0 and stats["to_client"]["lost"] > 0  # the loss was real
    # duplication and reordering (5 %) are sure to show on the busy direction (about a thousand datagrams of
    # telemetry); the ground station's side carries too few (tens) to count on them
    assert stats["to_client"]["duplicated"] > 0 and stats["to_client"]["reordered"] > 0


def test_upload_time_at_0_10_20_percent_loss(proxied):
    proxy, link = proxied
    mission = paper_mission_items()
    times_s: dict[float, list[float]] = {}
    failed: dict[float, int] = {}
    for loss in (0.0, 0.1, 0.2):
        impairment = Impairment(loss=loss, duplicate=0.05 if loss else 0.0, reorder=0.05 if loss else 0.0)
        proxy.set_impairments(to_client=impairment, to_vehicle=impairment)
        for k in range(3):
            # a different altitude each time, so each upload replaces the stored mission
            items = [PlanItem.waypoint(p.x, p.y, p.z + 0.5 * k + loss, yaw_deg=p.p4) for p in mission]
            for _ in range(UPLOAD_ATTEMPTS):
                started = time.monotonic()
                try:
                    link.upload_mission(items, retries=CLIENT_RETRIES, timeout_s=60.0)
                except MavlinkClientError:
                    failed[loss] = failed.get(loss, 0) + 1
                    continue
                times_s.setdefault(loss, []).append(time.monotonic() - started)
                break
            settle(proxy, link)
    print("upload of the 9-item paper mission [s]: " + "; ".join(
        f"{loss:.0%} loss: " + ", ".join(f"{t:.3f}" for t in ts) for loss, ts in times_s.items())
        + f"; failed attempts {failed}")
    assert all(len(times_s.get(loss, [])) == 3 for loss in (0.0, 0.1, 0.2)), (times_s, failed)
    assert failed.get(0.0, 0) == 0 and max(times_s[0.0]) < 1.0  # a clean loopback upload is quick


def test_a_stale_upload_ack_does_not_break_the_next_download(proxied):
    # GIVEN a finished upload whose last item the link duplicated (delivered again after the ACK)
    _, link = proxied
    mission = paper_mission_items()[:2]
    link.upload_mission(mission)
    link.send(mission[-1].to_message(len(mission) - 1, link.target_system, link.target_component))
    # WHEN the ground station downloads at once THEN the autopilot's repeated ACK does not end the download
    assert same(link.download_mission(), mission)
