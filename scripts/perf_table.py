"""The README's performance table from a pytest-benchmark JSON file: one row per timing, the machine named.

    python -m pytest tests/benchmarks --benchmark-only -o addopts="" -m "" --benchmark-json=perf.json
    python scripts/perf_table.py perf.json                      # print the table
    python scripts/perf_table.py perf.json --before old.json    # with an earlier run's medians beside it
    python scripts/perf_table.py perf.json --readme             # and write it between README.md's perf markers
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from reports.readme import replace_block

START, END = "<!-- perf:start -->", "<!-- perf:end -->"
README = Path(__file__).resolve().parents[1] / "README.md"
# extra_info entries worth a column of their own, with their unit.
EXTRAS = {"extrapolated_10k_train_s": "s for 10 000 steps (extrapolated)", "iterations": "Ipopt iterations",
          "eval_s_per_day": "s per validation day", "resolves": "re-solves"}


def _seconds(value: float) -> str:
    if value < 1e-3:
        return f"{value * 1e6:.0f} µs"
    if value < 1.0:
        return f"{value * 1e3:.2f} ms"
    return f"{value:.2f} s"


def _extras(info: dict) -> str:
    return "; ".join(f"{info[k]:.3g} {unit}" for k, unit in EXTRAS.items() if k in info)


def perf_table(data: dict, before: dict | None = None) -> str:
    machine = data.get("machine_info", {})
    cpu = machine.get("cpu", {})
    commit = data.get("commit_info", {})
    lines = [
        f"Measured on {cpu.get('brand_raw', 'an unnamed CPU')} ({cpu.get('count', '?')} cores, "
        f"{cpu.get('arch_string_raw', machine.get('machine', '?'))}), Python {machine.get('python_version', '?')}, "
        f"commit {str(commit.get('id', '?'))[:7]}{' (dirty)' if commit.get('dirty') else ''}, "
        f"{data.get('datetime', '?')[:10]}; regenerate with `python scripts/perf_table.py FILE --readme`.",
        "",
        "| timing | median | min | rounds | notes |" + (" median before |" if before else ""),
        "|---|---|---|---|---|" + ("---|" if before else ""),
    ]
    earlier = {b["fullname"]: b["stats"]["median"] for b in (before or {}).get("benchmarks", [])}
    for bench in sorted(data["benchmarks"], key=lambda b: b["fullname"]):
        stats = bench["stats"]
        row = (f"| `{bench['name']}` | {_seconds(stats['median'])} | {_seconds(stats['min'])} | "
               f"{stats['rounds']} | {_extras(bench.get('extra_info', {}))} |")
        if before:
            row += f" {_seconds(earlier[bench['fullname']]) if bench['fullname'] in earlier else '–'} |"
        lines.append(row)
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("json", type=Path, help="a pytest-benchmark --benchmark-json file")
    parser.add_argument("--before", type=Path, help="an earlier run's JSON: its medians in a column beside")
    parser.add_argument("--readme", action="store_true", help="write the table into README.md")
    args = parser.parse_args()
    table = perf_table(json.loads(args.json.read_text()),
                       json.loads(args.before.read_text()) if args.before else None)
    print(table)
    if args.readme:
        README.write_text(replace_block(README.read_text(), START, END, table))


if __name__ == "__main__":
    main()
