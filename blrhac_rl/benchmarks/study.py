"""A whole study's flow under load (``study/`` metrics): simulated participants through consent, instructions,
a practice, two conditions and the questionnaire against one ``serve.py study=...`` process, and the SQLite
record checked after killing it. Needs the serve extra (this module imports it)."""

from __future__ import annotations

from ..assistant.study_load import TARGET_P99_MS, study_benchmark


def run(cfg) -> dict:
    return study_benchmark(participants=cfg.study_participants, rate=cfg.study_rate)


def _met(ok: bool) -> str:
    return "met" if ok else "NOT met"


def format(result: dict) -> str:
    r, met = result, result["study/met"]
    lines = [
        f"study flow ({r['study/participants']:,} simulated participants, kitchen, BLR-HAC and Linear within subjects, "
        f"1 practice + 2 x 2 episodes, one server process): {r['study/requests']:,} requests "
        f"({r['study/step_requests']:,} steps) in {r['study/wall_s']:.1f} s; offered {r['study/offered_requests_per_s']:,.0f} "
        f"requests/s (seeded think times), achieved {r['study/achieved_requests_per_s']:,.1f}/s while every participant "
        f"was in the flow ({r['study/overall_requests_per_s']:,.1f}/s over the whole run; {r['study/late_requests']:,} "
        f"requests sent late, p99 {r['study/late_ms_p99']:.0f} ms)",
        f"  round trip p50 {r['study/round_trip_ms_p50']:.1f} ms, p99 {r['study/round_trip_ms_p99']:.1f} ms over every "
        f"request (target p99 <= {TARGET_P99_MS:.0f} ms: {_met(met['round_trip_p99'])}); step requests p50 "
        f"{r['study/step_round_trip_ms_p50']:.1f} ms, p99 {r['study/step_round_trip_ms_p99']:.1f} ms; server CPU "
        f"{r['study/server_cpu_ms_per_request']:.2f} ms per request (so one process serves at most "
        f"{r['study/server_capacity_requests_per_s']:,.0f} requests/s), RSS {r['study/server_rss_mib']:.0f} MiB",
        "  p50 / p99 / max ms by request: " + ", ".join(
            f"{kind} {v['p50']:.1f} / {v['p99']:.1f} / {v['max']:.0f} ({v['requests']:,})"
            for kind, v in r["study/round_trip_ms_by_kind"].items()),
        f"  machine: {r['study/cpus']} cores, load (1 min) {r['study/load_1min_before']:.1f} before the run, "
        f"{r['study/load_1min_after']:.1f} at its end (the benchmark's own clients and server included)",
        f"  5xx {r['study/5xx']:,} (target 0: {_met(met['no_5xx'])}), transport errors {r['study/transport_errors']:,}, "
        f"4xx {r['study/4xx']:,}, unexpected answers {r['study/unexpected_answers']:,}; durable after a SIGKILL: "
        f"{r['study/durable_steps']:,} of {r['study/acknowledged_corrections']:,} acknowledged corrections "
        f"({r['study/db_corrections']:,} in SQLite), {r['study/participants_done_durable']:,} of "
        f"{r['study/participants_done']:,} participants with their completion code done with their answers "
        f"(target every step: {_met(met['every_step_durable'])})",
    ]
    for error in r["study/errors"][:5]:
        lines.append(f"  failed: {error['request']} {error['body']} -> {error['status']} {error['answer'][:300]}")
    for error in r["study/server_errors"][:5]:
        frames = " <- ".join(f.split(": ", 1)[0] for f in reversed(error["frames"][-4:]))
        lines.append(f"  server log: {error['request']}: {error['exception']} (at {frames})")
    return "\n".join(lines)
