#!/usr/bin/env python3
"""Markdown tables of `hswarm cluster faults --json F` and `hswarm cluster scale --json F`.

    python3 deploy/cluster/tables.py results/cluster/faults.json results/cluster/scaling.json
"""

import json
import sys


def fmt(v):
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "**no**"
    if isinstance(v, float):
        if abs(v) >= 100:
            return f"{v:.0f}"
        return f"{v:.4f}".rstrip("0").rstrip(".") if abs(v) < 1 or v == 1 else f"{v:.3g}"
    if isinstance(v, list):
        return ", ".join(map(str, v)) if len(v) <= 3 else f"{len(v)} agents"
    return str(v)


FAULTS = ["scenario", "routers", "planes", "replicas", "stayed_up", "steps", "p50_us", "p99_us",
          "deadline_steps", "missing_bits", "deaths", "rejoins", "recovery_s", "plane_back_s",
          "plant_cpu_us_per_step", "agreement", "agent_to_agent", "load_before"]
SCALE = ["agents", "hosts", "p50_us", "p99_us", "step_p50_us", "plant_cpu_us_per_step",
         "router_cpu_us_per_step", "agent_loop_cpu_us_per_state", "msgs_per_step",
         "missing_bits", "agreement", "load_before"]


def table(rows, cols):
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        if "error" in r:
            out.append(f"| {r['scenario']} | {r.get('routers')} | " + "crashed: "
                       + r["error"][-160:].replace("|", "/") + " |")
            continue
        if "scenario" in r and not r.get("stayed_up"):
            r = dict(r, recovery_s=None)  # fell first: the fault's end was never reached
        elif r.get("faults_not_applied"):  # up, but the run ended before these faults
            r = dict(r, stayed_up=f"yes, without {len(r['faults_not_applied'])} fault(s)")
        if "scenario" in r:  # a plane's outage: lost all tokens -> first token back (s)
            outs = r.get("plane_outages_s") or []
            r = dict(r, plane_back_s=", ".join(
                f"r{o['plane']} {'never' if o['back_after_s'] is None else o['back_after_s']}"
                for o in outs) or None, planes="yes" if r.get("planes") else "no")
        out.append("| " + " | ".join(fmt(r.get(c)) for c in cols) + " |")
    return "\n".join(out)


for path in sys.argv[1:]:
    rows = json.load(open(path))
    print(f"\n{path}\n")
    print(table(rows, SCALE if rows and "agents" in rows[0] and "scenario" not in rows[0]
                else FAULTS))
