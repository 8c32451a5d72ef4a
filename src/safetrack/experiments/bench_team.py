"""Team-mode sections of `safetrack bench` (reference 7): speed and bytes per step over both
transports, and what message loss and a robot's death cost against the centralized run."""

from __future__ import annotations

import numpy as np

from safetrack.config import Scenario, load_scenario
from safetrack.experiments.bench_core import Section, about, each


def team_scenario(n: int, steps: int) -> Scenario:
    """The paper's setting (5 targets) with n robots: the built-in paper-n4m5 / paper-n6m5,
    else paper-n6m5 with the robots on a grid 3.5 m apart (connected at r_c = 10)."""
    if n in (4, 5, 6):
        return load_scenario(f"paper-n{n}m5", steps=steps)
    data = load_scenario("paper-n6m5", steps=steps).model_dump(mode="json")
    data["name"] = f"team-n{n}m5"
    data["robots"]["initial"] = {"layout": "grid", "count": n, "spacing": 3.5}
    return Scenario.model_validate(data)


def _median(rows: list[dict], key: str) -> float:
    return float(np.median([row[key] for row in rows]))


def bench_team(sizes=(4, 6, 10), steps: int = 10, transports=("memory", "zenoh")) -> list[dict]:
    """Per size and transport: the median wall time of a step (steps 2.., the first pays
    for the robots' first calls), its parts (the slowest robot's plan, safety filter and
    estimate), the bytes the radio delivered and the bytes between world and robots."""
    from safetrack.team.launch import run_team

    rows = []
    for n in sizes:
        for transport in transports:
            scenario = team_scenario(n, steps)
            scenario = scenario.model_copy(
                update={"team": scenario.team.model_copy(update={"transport": transport})}
            )
            result = run_team(scenario)
            network, metrics = result.network[2:], result.metrics[2:]
            rows.append(
                {
                    "section": "team",
                    "N": n,
                    "transport": transport,
                    "steps": steps,
                    "step_ms": _median(network, "step_wall_ms"),
                    "plan_ms": _median(metrics, "plan_ms"),
                    "safety_ms": _median(metrics, "safety_ms"),
                    "estimate_ms": _median(metrics, "estimate_ms"),
                    "radio_bytes": _median(network, "bytes_delivered"),
                    "transport_bytes": _median(network, "transport_bytes"),
                    "sub_rounds": _median(network, "sub_rounds"),
                }
            )
    return rows


def bench_team_loss(
    names=("paper-n4m5", "paper-n5m5", "paper-n6m5"), losses=(0.1, 0.3), steps: int = 50
) -> list[dict]:
    """Message loss on the paper settings (memory transport, flood, replicated greedy)
    against the centralized run of the same seed, and the built-in team-n6m5-relay."""
    from safetrack.sim.loop import run_scenario
    from safetrack.team.launch import run_team

    rows = []
    for name in names:
        central = run_scenario(load_scenario(name, steps=steps))
        central_err = max(m["sq_err_targets"] for m in central.metrics[10:])
        for loss in losses:
            result = run_team(load_scenario(name, steps=steps, loss=loss))
            rows.append(_loss_row(name, loss, result, central_err))
    relay = run_team(load_scenario("team-n6m5-relay"))  # its own 50 steps: it dies at 25
    death = relay.team["faults"][0]["step"]
    after = relay.metrics[death:]
    d_min = relay.scenario.safety.d_min
    row = _loss_row("team-n6m5-relay", relay.scenario.network.loss, relay, None)
    row.update(
        section="team_relay",
        death_step=death,
        disconnected_after=sum(m["lambda2_true"] <= 0 for m in after),
        min_dist_after=min(m["min_dist_true"] for m in after),
        below_d_min_minus_half=sum(m["min_dist_true"] < d_min - 0.5 for m in relay.metrics[1:]),
        sq_err_targets_after=float(np.mean([m["sq_err_targets"] for m in after])),
        sq_err_targets_before=float(
            np.mean([m["sq_err_targets"] for m in relay.metrics[10:death]])
        ),
    )
    rows.append(row)
    return rows


def _loss_row(name, loss, result, central_err) -> dict:
    metrics, network = result.metrics[1:], result.network[1:]
    return {
        "section": "team_loss",
        "scenario": name,
        "loss": loss,
        "min_lambda2_true": min(m["lambda2_true"] for m in metrics),
        "min_dist_true": min(m["min_dist_true"] for m in metrics),  # from step 1
        "max_sq_err_targets_after_10": max(m["sq_err_targets"] for m in result.metrics[10:]),
        "central_max_sq_err_targets_after_10": central_err,
        "max_spread_robots": max(r["belief_spread_robots"] for r in network),
        "max_spread_targets": max(r["belief_spread_targets"] for r in network),
        "median_spread_targets": _median(network, "belief_spread_targets"),
        "dropped": int(sum(r["messages_dropped"] for r in network)),
        "delivered": int(sum(r["messages_delivered"] for r in network)),
    }


def format_team_row(row: dict) -> str:
    if row["section"] == "team_auth":
        return (
            f"team door {row['mode']:6s}: open a linked session {row['open_ms']:6.2f} ms, "
            f"round trip of {row['payload_bytes']} B median {row['round_trip_median_ms']:.3f} "
            f"ms over {row['round_trips']}"
        )
    central = row.get("central_max_sq_err_targets_after_10")
    central = "" if central is None else f" (centralized {central:.2f})"
    if row["section"] == "team":
        return (
            f"team N={row['N']:<3} {row['transport']:6s} step {row['step_ms']:7.1f} ms "
            f"(slowest robot: plan {row['plan_ms']:.1f}, safety {row['safety_ms']:.1f}, "
            f"estimate {row['estimate_ms']:.1f} ms; {row['sub_rounds']:.0f} sub-rounds); radio "
            f"{row['radio_bytes'] / 1e3:.1f} kB, world<->robots {row['transport_bytes'] / 1e3:.1f} "
            "kB per step"
        )
    line = (
        f"team {row['scenario']:15s} loss {row['loss']:.1f}: min true lambda2 "
        f"{row['min_lambda2_true']:.4f}, min true distance from step 1 "
        f"{row['min_dist_true']:.2f} m, max target sq. error after step 10 "
        f"{row['max_sq_err_targets_after_10']:.2f} m^2{central}; belief spread max "
        f"robots {row['max_spread_robots']:.2f} m, targets {row['max_spread_targets']:.2f} m "
        f"(median {row['median_spread_targets']:.2f}); dropped {row['dropped']} of "
        f"{row['dropped'] + row['delivered']}"
    )
    if row["section"] == "team_relay":
        line += (
            f"\n    robot lost at step {row['death_step']}: survivors' true graph disconnected "
            f"in {row['disconnected_after']} steps after it, min true distance after it "
            f"{row['min_dist_after']:.2f} m, steps below d_min - 0.5 m: "
            f"{row['below_d_min_minus_half']}; target sq. error mean before "
            f"{row['sq_err_targets_before']:.2f}, after {row['sq_err_targets_after']:.2f} m^2"
        )
    return line


def bench_team_auth(round_trips: int = 200, payload_bytes: int = 4096) -> list[dict]:
    """What the team's door costs (reference 7.6), per way of keeping outsiders out: no
    check, Zenoh's user-password authentication (what team mode uses) and TLS with a
    certificate made for the run: the time to open a session linked to a router (its
    handshake), and the median round trip of a ``payload_bytes`` record (session ->
    router -> session) over loopback. TLS needs the ``openssl`` command to make its certificate."""
    import shutil
    import tempfile

    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for mode in ("none", "usrpwd", "tls"):
            if mode == "tls" and shutil.which("openssl") is None:
                continue
            rows.append(_auth_round_trips(mode, folder, round_trips, payload_bytes))
    return rows


def _auth_round_trips(mode: str, folder: str, round_trips: int, payload_bytes: int) -> dict:
    import json
    import queue
    import time
    from pathlib import Path

    import zenoh

    from safetrack.team.zenoh_transport import session_config  # the team's, as it opens them
    from safetrack.zenoh_session import Credentials, free_port

    credentials = Credentials.make(tempfile_in(folder)) if mode == "usrpwd" else None
    scheme = "tls" if mode == "tls" else "tcp"
    endpoint = f"{scheme}/127.0.0.1:{free_port()}"

    def config(**kwargs):
        c = session_config(credentials=credentials, **kwargs)
        if mode == "tls":
            key, cert, ca = (Path(folder, name) for name in ("key.pem", "cert.pem", "ca.pem"))
            if not cert.exists():
                _certificates(Path(folder))
            tls = {
                "listen_private_key": str(key),
                "listen_certificate": str(cert),
                "root_ca_certificate": str(ca),
                "verify_name_on_connect": False,
            }
            c.insert_json5("transport/link/tls", json.dumps(tls))
        return c

    router = zenoh.open(config(listen=[endpoint], mode="router"))
    echo = router.declare_subscriber("bench/ping", lambda s: router.put("bench/pong", s.payload))
    start = time.perf_counter()
    # A client: open returns once its link is up (a peer waits out a scouting delay).
    peer = zenoh.open(config(connect=[endpoint], mode="client"))
    open_ms = 1e3 * (time.perf_counter() - start)
    answers: queue.Queue = queue.Queue()
    pong = peer.declare_subscriber("bench/pong", lambda s: answers.put(len(s.payload)))
    payload = bytes(payload_bytes)
    times = []
    try:
        for k in range(round_trips + 20):  # the first ones wait for the routes
            start = time.perf_counter()
            peer.put("bench/ping", payload)
            try:
                answers.get(timeout=2.0)
            except queue.Empty:
                continue
            if k >= 20:
                times.append(1e3 * (time.perf_counter() - start))
    finally:
        pong.undeclare()
        echo.undeclare()
        peer.close()
        router.close()
    return {
        "section": "team_auth",
        "mode": mode,
        "open_ms": open_ms,
        "round_trip_median_ms": float(np.median(times)) if times else float("nan"),
        "round_trips": len(times),
        "payload_bytes": payload_bytes,
    }


def _certificates(folder) -> None:
    """A certificate authority for the run and a loopback certificate it signs (rustls, in
    Zenoh, refuses a self-signed certificate that is its own authority)."""
    import subprocess

    def openssl(*args: str) -> None:
        subprocess.run(["openssl", *args], check=True, capture_output=True, cwd=folder)

    curve = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    openssl("req", "-x509", *curve, "-days", "1", "-subj", "/CN=safetrack bench CA",
            "-keyout", "ca-key.pem", "-out", "ca.pem")  # fmt: skip
    openssl("req", *curve, "-subj", "/CN=localhost", "-keyout", "key.pem", "-out", "cert.csr")
    (folder / "ext.cnf").write_text(
        "basicConstraints=CA:FALSE\nsubjectAltName=IP:127.0.0.1,DNS:localhost\n"
    )
    openssl("x509", "-req", "-in", "cert.csr", "-CA", "ca.pem", "-CAkey", "ca-key.pem",
            "-CAcreateserial", "-days", "1", "-extfile", "ext.cnf", "-out", "cert.pem")  # fmt: skip


def tempfile_in(folder: str) -> str:
    """A fresh folder inside ``folder`` (one credentials file each)."""
    import tempfile

    return tempfile.mkdtemp(dir=folder)


PAPER = ("paper-n4m5", "paper-n5m5", "paper-n6m5")

SECTIONS = (
    Section(
        "team",
        lambda quick: bench_team((4,) if quick else (4, 6, 10), 4 if quick else 10),
        each(format_team_row),
        ("team",),
        about(bench_team),
    ),
    Section(
        "team-auth",
        lambda quick: bench_team_auth(20 if quick else 200),
        each(format_team_row),
        ("team_auth",),
        about(bench_team_auth),
    ),
    Section(
        "team-loss",
        lambda quick: bench_team_loss(
            PAPER[:1] if quick else PAPER, (0.3,) if quick else (0.1, 0.3), 12 if quick else 50
        ),
        each(format_team_row),
        ("team_loss", "team_relay"),
        about(bench_team_loss),
    ),
)
