"""Side-by-side diagnostics of pretraining runs (one directory per method, each with metrics.jsonl):
loss terms, Q parts, offset-target lengths, the PIT magnitude check and the step time, as means over
the last N steps of each run. Writes a Markdown table with where the numbers came from.

  python3 scripts/checks/compare_pretrain_runs.py --label before=DIR@COMMIT --label after=DIR@COMMIT \
      --methods dos pointins ghostpoint --last 10 --out docs/results/objective-before-after.md
"""
import argparse
import datetime
import json
import os
import platform
import sys

KEYS = [
    ("loss.total", "total"),
    ("loss.sem_vis", "sem_vis"),
    ("loss.sem_cross", "sem_cross"),
    ("loss.geo_vis", "geo_vis"),
    ("loss.geo_cross", "geo_cross"),
    ("loss.sem_nvis", "sem_nvis"),
    ("loss.geo_nvis", "geo_nvis"),
    ("q.vis", "Q_vis"),
    ("q.mask", "Q_mask"),
    ("q.unobs", "Q_unobs"),
    ("n_instances", "instances"),
    ("offset_target_len_vis", "‖δ̃‖ V^vis (m)"),
    ("offset_target_len_unobs", "‖δ̃‖ Q_unobs (m)"),
    ("mean_pit_magnitude", "mean PIT ‖Õ‖ (m)"),
]


def rows(path):
    with open(path) as f:
        return [json.loads(l) for l in f if l.strip()]


def mean(vals):
    vals = [v for v in vals if isinstance(v, (int, float))]
    return sum(vals) / len(vals) if vals else None


def fmt(v):
    if v is None:
        return "–"
    return f"{v:.0f}" if abs(v) >= 100 else f"{v:.3f}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--label", action="append", required=True, help="NAME=DIR@COMMIT")
    ap.add_argument("--methods", nargs="+", default=["dos", "pointins", "ghostpoint"])
    ap.add_argument("--last", type=int, default=10)
    ap.add_argument("--out", required=True)
    ap.add_argument("--remark", action="append", default=[], help="a line added under the header (load, caveats)")
    a = ap.parse_args()
    labels = []
    for l in a.label:
        name, rest = l.split("=", 1)
        d, _, commit = rest.partition("@")
        labels.append((name, d, commit))
    lines = [
        "# Pretraining diagnostics side by side",
        "",
        f"Written {datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')} by",
        f"`python3 {' '.join(sys.argv)}` on {platform.node()} ({os.cpu_count()} cores, {platform.machine()}).",
        "",
        f"Means over the last {a.last} steps of each run (`metrics.jsonl`); – = not written by that build.",
        "Step time = the sum of the row's `time.*` parts (ms → s). Runs:",
        "",
    ]
    for name, d, commit in labels:
        lines.append(f"- **{name}**: `{d}` (commit `{commit}`)")
    lines.append("")
    lines += [f"> {r}" for r in a.remark]
    if a.remark:
        lines.append("")
    header = "| method | build | " + " | ".join(h for _, h in KEYS) + " | s / step |"
    lines += [header, "|" + "---|" * (len(KEYS) + 3)]
    for m in a.methods:
        for name, d, _ in labels:
            p = os.path.join(d, m, "metrics.jsonl")
            if not os.path.exists(p):
                lines.append(f"| {m} | {name} | " + " | ".join("–" for _ in KEYS) + " | – |")
                continue
            r = rows(p)[-a.last:]
            vals = [fmt(mean([x.get(k) for x in r])) for k, _ in KEYS]
            t = mean([sum(v for k, v in x.items() if k.startswith("time.") and isinstance(v, (int, float))) / 1e3 for x in r])
            lines.append(f"| {m} | {name} | " + " | ".join(vals) + f" | {fmt(t)} |")
    os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
    with open(a.out + ".tmp", "w") as f:
        f.write("\n".join(lines) + "\n")
    os.replace(a.out + ".tmp", a.out)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
