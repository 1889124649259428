"""
End-to-end training speed on the vector tasks, side by side: a table of rows that ``defaults_study.py --speed``
appended to ``benchmarks/results/speed.jsonl``, with each row's ratio to a reference row of the same script run
(RecurrentPPO with 8 envs), written into docs/benchmarks.md.

    python benchmarks/defaults_study.py --env FlickerCartPole-v1 --name speed-X --seeds 0 --timesteps 20000 --speed \\
        --results benchmarks/results/speed.jsonl        # one row per run; --algo rppo --n-envs 8 for the reference
    python benchmarks/speed_table.py --reference speed-rppo-X speed-X ...   # the rows of one script run

Only rows run together compare: steps/s on one machine moved by 2× between sessions (docs/results.md).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from _report import write_section  # benchmarks/ is on sys.path when run as a script

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "speed.jsonl"
DOC = ROOT / "docs" / "benchmarks.md"
SECTION = "vector-speed"


def read_rows(results: Path, names: list[str]) -> list[dict]:
    """
    The last row of each name in ``results``, in the order of ``names``.

    :param results: A JSON-lines file of ``defaults_study.py`` rows.
    :param names: The rows' ``name`` fields.
    :return: One row per name.
    :raises ValueError: for a name with no row (the names found are listed).
    """
    rows: dict[str, dict] = {}
    for line in results.read_text().splitlines():
        if line.strip():
            row = json.loads(line)
            rows[row["name"]] = row
    missing = [name for name in names if name not in rows]
    if missing:
        raise ValueError(f"no row named {missing} in {results}; its names: {sorted(rows)}")
    return [rows[name] for name in names]


def _setting(row: dict) -> str:
    kwargs = ", ".join(f"{k}={v}" for k, v in row.get("kwargs", {}).items())
    return f"{row['algo']} ({row['n_envs']} env{'s' if row['n_envs'] > 1 else ''}){': ' + kwargs if kwargs else ''}"


def speed_table(rows: list[dict], reference: dict) -> str:
    """
    A markdown table: steps/s, the ratio to ``reference`` and, for sb3_adrqn rows, where the time goes.

    :param rows: ``defaults_study.py`` rows (``steps_per_s``; sb3_adrqn's also ``timers`` and ``n_updates``).
    :param reference: The row the ratios divide by.
    """
    lines = [
        f"| run | setting | env steps | steps/s | vs `{reference['name']}` | updates | ms per update "
        "| of which sampling | acting ms per step | env ms per step |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        timers, updates, steps = row.get("timers"), row.get("n_updates"), row["timesteps"]
        if timers and updates:
            split = (
                f"{updates} | {1e3 * timers['train'] / updates:.1f} | {1e3 * timers['sample'] / updates:.2f} | "
                f"{1e3 * timers['predict'] / steps:.2f} | {1e3 * timers['env_step'] / steps:.2f}"
            )
        else:
            split = "– | – | – | – | –"
        ratio = row["steps_per_s"] / reference["steps_per_s"]
        lines.append(f"| `{row['name']}` | {_setting(row)} | {steps:,} | {row['steps_per_s']:.0f} | {ratio:.2f}× | {split} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("names", nargs="+", help="the rows to show (their `name`), from one script run")
    parser.add_argument("--reference", required=True, help="the row the ratios divide by (e.g. RecurrentPPO's)")
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--doc", type=Path, default=DOC, help="the markdown file to write the table into")
    parser.add_argument("--no-write", action="store_true", help="print the table only")
    args = parser.parse_args(argv)
    names = list(dict.fromkeys([*args.names, args.reference]))
    rows = read_rows(args.results, names)
    table = speed_table(rows, rows[names.index(args.reference)])
    print(table)
    if not args.no_write:
        command = " ".join(["python benchmarks/speed_table.py", *map(shlex.quote, (argv or sys.argv[1:]))])
        section = (
            f"<!-- {SECTION} -->\n## End-to-end training speed on the vector tasks (CPU, side by side)\n\n"
            "Rows of one script run (`defaults_study.py --speed`: flickering CartPole, no evaluations, one torch "
            "thread), each against the reference row. `ms per update` is the time in `train()` (sampling included) "
            "per gradient step; acting and env times are per env step.\n\n"
            f"{table}\n\n```bash\n{command}\n```\n<!-- /{SECTION} -->\n"
        )
        write_section(args.doc, SECTION, section, "Benchmarks")


if __name__ == "__main__":
    main()
