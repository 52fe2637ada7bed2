"""Speed and memory figures of blrhac-rl, printed and written as JSON.

    python recipes/benchmark.py                       # everything
    python recipes/benchmark.py --sections env        # only the environment figures
    python recipes/benchmark.py --skip-paper          # skip the 25 M-step paper-scale generation
"""

import argparse
import json

from blrhac_rl import benchmarks

SECTIONS = ("env",)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sections", nargs="+", default=list(SECTIONS), choices=SECTIONS)
    parser.add_argument("--out", default="results/benchmark.json", help="where to write the JSON figures")
    parser.add_argument("--seconds", type=float, default=2.0, help="measuring time per throughput figure")
    parser.add_argument("--batch-size", type=int, default=8192, help="parallel episodes of the TorchRL path")
    parser.add_argument("--skip-paper", action="store_true", help="skip the paper-scale large generation")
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
    print(f"wrote {benchmarks.write_json(results, args.out)}")
    print(json.dumps(results["machine"]))


if __name__ == "__main__":
    main()
