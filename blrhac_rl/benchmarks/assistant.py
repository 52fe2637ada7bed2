"""The live assistant's figures (``serve/`` metrics): concurrent simulated people against one server process, its
RSS with many live sessions, exporting recorded episodes. Needs the serve extra (this module imports it)."""

from __future__ import annotations

from ..assistant.benchmark import serve_benchmark


def assistant_benchmark(preset: str = "large", people: int = 50, episodes: int = 4, live_sessions: int = 1000,
                        export_episodes: int = 10_000, sync: str = "normal") -> dict:
    """50 concurrent clients against one server process, its RSS with 1,000 live sessions, exporting 10,000
    recorded episodes."""
    return serve_benchmark(preset, people, episodes, live_sessions, export_episodes, sync)


def run(cfg) -> dict:
    return assistant_benchmark(cfg.assistant_preset, people=cfg.assistant_people, live_sessions=cfg.assistant_live_sessions,
                               export_episodes=cfg.assistant_export_episodes)


def format(result: dict) -> str:
    serve = result
    return "\n".join([
        f"assistant ({serve['serve/preset']}, {serve['serve/clients']} simulated people, BLR-HAC, one server process, "
        f"one correct + propose request per click): offered {serve['serve/offered_corrections_per_s']:,.0f} corrections/s (seeded think "
        f"times): round trip p50 {serve['serve/round_trip_ms_p50']:.1f} ms, p99 {serve['serve/round_trip_ms_p99']:.1f} ms "
        f"after the warm-up, {serve['serve/corrections_per_s']:,.0f} corrections/s completed "
        f"({serve['serve/late_clicks']:,} clicks sent late, p99 {serve['serve/late_ms_p99']:.0f} ms); warm-up episode "
        f"(psi at every decision) p50 {serve['serve/warmup_round_trip_ms_p50']:.1f} / p99 "
        f"{serve['serve/warmup_round_trip_ms_p99']:.1f} ms; server CPU per correction {serve['serve/server_cpu_ms_per_correction']:.2f} ms "
        f"after the warm-up ({serve['serve/warmup_server_cpu_ms_per_correction']:.2f} ms in it)",
        f"  at half the rate: round trip p50 {serve['serve/half_rate_round_trip_ms_p50']:.1f} ms, p99 "
        f"{serve['serve/half_rate_round_trip_ms_p99']:.1f} ms, {serve['serve/half_rate_corrections_per_s']:,.0f} corrections/s "
        f"completed ({serve['serve/half_rate_late_clicks']:,} clicks late)",
        f"  no think time: capacity {serve['serve/capacity_corrections_per_s']:,.0f} corrections/s (round trip p50 "
        f"{serve['serve/saturated_round_trip_ms_p50']:.1f} ms = people / throughput); {serve['serve/durable_steps']:,} "
        f"of {serve['serve/all_corrections']:,} steps in SQLite; RSS {serve['serve/rss_mib_live_sessions']:.0f} MiB with "
        f"{serve['serve/live_sessions']:,} live sessions; export of {serve['serve/export_episodes']:,} episodes "
        f"{serve['serve/export_s']:.1f} s",
    ])
