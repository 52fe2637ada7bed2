"""Speed and memory figures of blrhac-rl, printed and written as JSON.

    python recipes/benchmark.py                       # everything
    python recipes/benchmark.py --sections env        # only the environment figures
    python recipes/benchmark.py --skip-paper          # skip the 25 M-step paper-scale generation
    python recipes/benchmark.py --sections training adaptation
    python recipes/benchmark.py --sections scale      # the authors' model size: samples/s, peak RSS, MFU, DDP
    python recipes/benchmark.py --sections assistant  # the live assistant (needs the serve extra)
"""

import argparse
import json

from blrhac_rl import benchmarks

SECTIONS = ("env", "training", "adaptation", "zero_shot_wall", "scale", "assistant")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sections", nargs="+", default=list(SECTIONS), choices=SECTIONS)
    parser.add_argument("--out", default="results/benchmark.json", help="where to write the JSON figures")
    parser.add_argument("--seconds", type=float, default=2.0, help="measuring time per throughput figure")
    parser.add_argument("--batch-size", type=int, default=8192, help="parallel episodes of the TorchRL path")
    parser.add_argument("--skip-paper", action="store_true", help="skip the paper-scale large generation")
    parser.add_argument("--scale-preset", default="large", help="env of the authors-size training figures")
    parser.add_argument("--scale-steps", type=int, default=4, help="training steps per run of the scale section")
    args = parser.parse_args()

    results = {"machine": benchmarks.machine()}
    if "env" in args.sections:
        env = benchmarks.env_benchmark(batch_size=args.batch_size, seconds=args.seconds)
        print("env steps/s       torchrl       gym   ratio  peak RSS MiB")
        for name, row in env.items():
            print(
                f"  {name:<8} {row['torchrl_steps_per_s']:>12,.0f} {row['gym_steps_per_s']:>9,.0f} "
                f"{row['ratio']:>7.0f}x {row['peak_rss_mib']:>8.0f}"
            )
        results["env"] = env
        if not args.skip_paper:
            paper = benchmarks.paper_generation("large")
            print(
                f"paper-scale large to disk: {paper['transitions']:,} transitions in {paper['wall_s']:.1f} s "
                f"({paper['transitions'] / paper['wall_s']:,.0f} steps/s), peak RSS {paper['peak_rss_mib']:.0f} MiB, "
                f"{paper['disk_mib']:.0f} MiB on disk"
            )
            results["paper_generation_large"] = paper
    if "training" in args.sections:
        training = benchmarks.training_benchmark()
        print("training (small, quick config)  samples/s   bare loop   data-path overhead   decision p50/p99 (us)")
        for name, row in training["backbones"].items():
            lat = row["decision_latency"]
            print(
                f"  {name:<16} {row['train_samples_per_s']:>14,.0f} {row['bare_samples_per_s']:>11,.0f} "
                f"{100 * row['data_path_overhead']:>+19.1f}% {lat['median_us']:>10,.0f} / {lat['p99_us']:,.0f}"
            )
        results["training"] = training
    if "adaptation" in args.sections:
        bilinear = benchmarks.bilinear_decision_latency("large")
        print(f"bilinear decision (large, batch 1, no psi): p50 {bilinear['median_us']:.1f} us, p99 {bilinear['p99_us']:.1f} us")
        adapt = benchmarks.adaptation_benchmark("large")
        lat = adapt["update_latency"]
        print(
            f"update latency (large, batch 1): BLR-HAC {lat['blrhac']['median_us']:,.1f} us, Online Transformer "
            f"{lat['online_transformer']['median_us']:,.0f} us -> ratio {adapt['update_ratio_online_transformer_over_blrhac']:,.0f}x"
        )
        dec = adapt["decision_latency_after_warmup"]
        print(
            f"decision latency after the warm-up (large, batch 1): BLR-HAC p50 {dec['blrhac']['median_us']:,.1f} / "
            f"p99 {dec['blrhac']['p99_us']:,.1f} us, Online Transformer p50 {dec['online_transformer']['median_us']:,.0f} / "
            f"p99 {dec['online_transformer']['p99_us']:,.0f} us"
        )
        for name, rate in adapt["person_steps_per_s"].items():
            people = adapt["people"]["online_transformer" if name.startswith("online") else name]
            print(f"batched adaptation throughput (large, {people} people): {name} {rate:,.0f} person-steps/s")
        print(f"Online Transformer protocol, unfused over fused attention: {adapt['online_transformer_speedup_unfused_over_fused']:.2f}x")
        results["bilinear_decision"] = bilinear
        results["adaptation"] = adapt
    if "zero_shot_wall" in args.sections:
        wall = benchmarks.zero_shot_wall_time("small")
        print(f"recipes/zero_shot.py env=small scale=quick from scratch: {wall['wall_s']:.0f} s")
        results["zero_shot_wall"] = wall
    if "scale" in args.sections:
        scale = benchmarks.scale_benchmark(args.scale_preset, steps=args.scale_steps)
        ours, bare, ddp, ref = scale["ours"], scale["bare"], scale["ddp"], scale["authors_code"]
        print(f"authors-size pretraining ({scale['preset']}, batch 640 in micro-batches of {scale['micro_batch']}, {scale['threads']} threads; "
              f"fp32 matmul peak {scale['matmul_peak_gflops']:.0f} GFLOP/s, {scale['model_gflops_per_sample']:.2f} GFLOP per sample)")
        print("                      samples/s   peak RSS MiB    MFU")
        print(f"  ours (recipe)       {ours['samples_per_s']:>9.1f} {ours['peak_rss_mib']:>14,.0f} {100 * ours['mfu']:>5.0f}%"
              f"   wall {ours['wall_s']:.0f} s for {scale['steps']} steps, fixed cost {ours['fixed_s']:.0f} s")
        print(f"  bare PyTorch loop   {bare['samples_per_s']:>9.1f} {bare['peak_rss_mib']:>14,.0f} {100 * bare['mfu']:>5.0f}%")
        print(f"  authors' code       {ref['samples_per_s']:>9.1f} {ref['peak_rss_gib'] * 1024:>14,.0f}")
        print(f"  -> {scale['speedup_over_authors']:.1f}x the authors' samples/s (target >= 3x), "
              f"{100 * scale['rss_over_authors']:.1f}% of their memory (target <= 10%), MFU target >= 35%: met {scale['met']}")
        print(f"  DDP, 2 gloo processes x {ddp['threads_per_process']} thread: {ddp['samples_per_s']:.1f} samples/s, "
              f"scaling efficiency {100 * ddp['scaling_efficiency']:.0f}% of 1 process x {scale['threads']} threads")
        results["scale"] = scale
    if "assistant" in args.sections:
        serve = benchmarks.assistant_benchmark()
        print(
            f"assistant ({serve['serve/preset']}, {serve['serve/clients']} simulated people, BLR-HAC, one server process, "
            f"one correct + propose request per click): offered {serve['serve/offered_corrections_per_s']:,.0f} corrections/s (seeded think "
            f"times): round trip p50 {serve['serve/round_trip_ms_p50']:.1f} ms, p99 {serve['serve/round_trip_ms_p99']:.1f} ms "
            f"after the warm-up, {serve['serve/corrections_per_s']:,.0f} corrections/s completed "
            f"({serve['serve/late_clicks']:,} clicks sent late, p99 {serve['serve/late_ms_p99']:.0f} ms); warm-up episode "
            f"(psi at every decision) p50 {serve['serve/warmup_round_trip_ms_p50']:.1f} / p99 "
            f"{serve['serve/warmup_round_trip_ms_p99']:.1f} ms; server CPU per correction {serve['serve/server_cpu_ms_per_correction']:.2f} ms "
            f"after the warm-up ({serve['serve/warmup_server_cpu_ms_per_correction']:.2f} ms in it)"
        )
        print(
            f"  at half the rate: round trip p50 {serve['serve/half_rate_round_trip_ms_p50']:.1f} ms, p99 "
            f"{serve['serve/half_rate_round_trip_ms_p99']:.1f} ms, {serve['serve/half_rate_corrections_per_s']:,.0f} corrections/s "
            f"completed ({serve['serve/half_rate_late_clicks']:,} clicks late)"
        )
        print(
            f"  no think time: capacity {serve['serve/capacity_corrections_per_s']:,.0f} corrections/s (round trip p50 "
            f"{serve['serve/saturated_round_trip_ms_p50']:.1f} ms = people / throughput); {serve['serve/durable_steps']:,} "
            f"of {serve['serve/all_corrections']:,} steps in SQLite; RSS {serve['serve/rss_mib_live_sessions']:.0f} MiB with "
            f"{serve['serve/live_sessions']:,} live sessions; export of {serve['serve/export_episodes']:,} episodes "
            f"{serve['serve/export_s']:.1f} s"
        )
        results["assistant"] = serve
    print(f"wrote {benchmarks.write_json(results, args.out)}")
    print(json.dumps(results["machine"]))


if __name__ == "__main__":
    main()
