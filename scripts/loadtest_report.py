#!/usr/bin/env python3
"""loadtest_report.py: the table and the summary plot of a set of scripts/loadtest.py runs.

Reads every DIR/*.json written by `loadtest.py --json` (default results/loadtest), writes
DIR/README.md (one row per run, the commands, the best and worst rows, issue 9's targets against
the figures) and DIR/loadtest.png (latency over time, one panel per run). Nothing is typed by hand:
rerun the runs, then this.

Usage: .venv/bin/python scripts/loadtest_report.py [--dir results/loadtest]
"""
from __future__ import annotations

import argparse
import json
import statistics
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from loadtest import draw, f1, mib  # noqa: E402


def load(d: Path) -> list[tuple[str, dict]]:
    runs = []
    for p in sorted(d.glob("*.json")):
        r = json.loads(p.read_text())
        if r.get("tool") == "scripts/loadtest.py":
            runs.append((p.stem, r))
    # REST runs first, then WS, then mixed; by client count
    runs.sort(key=lambda x: (bool(x[1]["args"]["ws"]) + 2 * bool(x[1]["args"]["rest"] and x[1]["args"]["ws"]),
                             x[1]["args"]["rest"] + x[1]["args"]["ws"]))
    return runs


def kind_of(r: dict) -> str:
    a = r["args"]
    return "mixed" if a["rest"] and a["ws"] else ("rest" if a["rest"] else "ws")


def row(name: str, r: dict) -> str:
    a = r["args"]
    k = kind_of(r)
    b = r[k] if k != "mixed" else None
    lat = r["total"]["latency_ms"]
    st = (b or r.get("rest") or {}).get("stages_ms") or {}
    fpc = (b or {}).get("fps_per_client") or {}
    mem = r["memory"]
    srv = pool = "-"
    if mem.get("before") and mem.get("after"):
        srv = f"{mib(mem['before']['server']['rss_bytes'])} → {mib(mem['after']['server']['rss_bytes'])}"
        pool = f"{mib(mem['before']['pool_rss_bytes'])} → {mib(mem['after']['pool_rss_bytes'])}"
    w = r.get("ws")
    ws_cols = ["-"] * 5
    if w:
        ws_cols = [f"{w['frames_received']} / {w['updates_sent']}", str(w["frames_coalesced"]),
                   f"{f1(w['behind_updates']['p95'])} / {f1(w['behind_ms']['p95'])}",
                   f"{f1(w['rest_to_still_ms']['p50'])} / {f1(w['rest_to_still_ms']['max'])}",
                   f"{w['frames_per_client']['min']} / {f1(w['frames_per_client']['median'], 0)}"]
    cpu = r["machine"].get("loadtest_cpu_fraction")
    pf = (r.get("cpu") or {}).get("ms_per_frame") or {}
    cpu_pf = (f"{f1(pf.get('server'), 2)} / {f1(pf.get('ranks'), 2)} / {f1(pf.get('loadtest'), 2)}"
              if pf.get("server") is not None else "-")
    cells = [f"`{name}`", f"{a['rest']} + {a['ws']}", f"{r['total']['fps']:.1f}",
             f"{f1(fpc.get('min'))} / {f1(fpc.get('median'))} / {f1(fpc.get('max'))}",
             f"{f1(lat['p50'])} / {f1(lat['p95'])} / {f1(lat['p99'])}",
             f"{f1(st.get('queue'), 2)}", f"{f1(st.get('render'), 2)}", f"{f1(st.get('encode'), 2)}",
             f"{f1(st.get('overhead'), 2)}", *ws_cols, str(r["errors"]["total"]), srv, pool,
             "-" if cpu is None else f"{100 * cpu:.0f}%", cpu_pf, load_text(r)]
    return "| " + " | ".join(cells) + " |"


HEADER = ("| run | REST + WS clients | frames/s total | frames/s per client min / median / max | latency p50 / p95 / p99 ms "
          "| queue ms | render ms | encode ms | server overhead ms | WS frames / updates | WS coalesced "
          "| WS behind p95 updates / ms | WS rest → still p50 / max ms | WS frames per client min / median "
          "| errors | server RSS MiB before → after | pool RSS MiB before → after | load test CPU "
          "| CPU ms per frame: server / ranks / load test | load average before → after |")


def load_text(r: dict) -> str:
    m = r["machine"]
    b, a = m.get("loadavg_before"), m.get("loadavg_after")
    return f"{b[0]:.1f} → {a[0]:.1f}" if b and a else "-"


def load_range(runs: list[tuple[str, dict]]) -> str:
    xs = [x for _, r in runs for x in ((r["machine"].get("loadavg_before") or [None])[0],
                                        (r["machine"].get("loadavg_after") or [None])[0]) if x is not None]
    return f"{min(xs):.1f}-{max(xs):.1f}" if xs else "?"


def steal_text(runs: list[tuple[str, dict]]) -> str:
    """The hypervisor's steal over the runs (cores the virtual machine wanted and did not get), when measured."""
    xs = [r["cpu"].get("steal_cores") for _, r in runs if r.get("cpu")]
    xs = [x for x in xs if x is not None]
    if not xs:
        return ""
    return (f" The hypervisor took {min(xs):.2f}-{max(xs):.2f} of the 2 cores from this virtual machine "
            "(steal, /proc/stat) during the runs: time no process of ours could run, in no load average.")


def extremes(runs: list[tuple[str, dict]], kind: str) -> list[str]:
    mine = [(n, r) for n, r in runs if kind_of(r) == kind]
    if not mine:
        return []
    # REST: total frames/s (throughput); WebSocket: the median client's frames/s (a WS client's frames are
    # capped by its update rate, so the total grows with clients while each client gets fewer)
    def key(x):
        return x[1]["total"]["fps"] if kind != "ws" else x[1]["ws"]["fps_per_client"]["median"]
    best, worst = max(mine, key=key), min(mine, key=key)
    measure = "total frames/s" if kind != "ws" else "median client's frames/s"
    label = {"rest": "REST", "ws": "WebSocket", "mixed": "mixed"}[kind]
    out = []
    for tag, (n, r) in (("best", best), ("worst", worst)):
        lat = r["total"]["latency_ms"]
        n_clients = r["args"]["rest"] + r["args"]["ws"]
        extra = ""
        if r.get("ws"):
            w = r["ws"]
            extra = (f"; {w['frames_coalesced']} of {w['updates_sent']} updates coalesced, frames up to "
                     f"{f1(w['behind_updates']['p95'])} updates ({f1(w['behind_ms']['p95'])} ms) behind at p95, "
                     f"still frame {f1(w['rest_to_still_ms']['max'])} ms after the rest at worst")
        per = r[kind]["fps_per_client"]["median"] if kind != "mixed" else None
        out.append(f"- {label} {tag} ({measure}): `{n}`, {n_clients} client{'s' if n_clients != 1 else ''}, "
                   f"{r['total']['fps']:.1f} frames/s in total ({f1(per)} per client, median), p50 {f1(lat['p50'])} ms, p95 {f1(lat['p95'])} ms, "
                   f"p99 {f1(lat['p99'])} ms, {r['errors']['total']} errors{extra}.")
    return out


def ratio_rounds_text(rounds: dict) -> str:
    """The 8-against-1 targets over loadtest_suite.py's interleaved rounds (rounds.json): medians, every round."""
    rs = rounds["rounds"]
    ratio = statistics.median(r["rest8_over_rest1"] for r in rs)
    p95 = statistics.median(r["p95_8_over_p50_1"] for r in rs)
    errors = sum(r["rest8"]["errors"] + r["rest1"]["errors"] for r in rs)
    listed = lambda key, fmt: ", ".join(format(r[key], fmt) for r in rs)  # noqa: E731
    return (f"- 8 REST clients against 1, {len(rs)} interleaved rounds after the rows (`rounds.json`; one and eight "
            f"clients alternating, {rounds['seconds']:g} s each): median {ratio:.2f}x the total frames/s (rounds "
            f"{listed('rest8_over_rest1', '.2f')}; worst {min(r['rest8_over_rest1'] for r in rs):.2f}x; target at "
            f"least 1.5x: {'met' if ratio >= 1.5 else 'not met'} by the median, "
            f"{sum(r['rest8_over_rest1'] >= 1.5 for r in rs)} of {len(rs)} rounds); 8-client p95 against the "
            f"one-client p50 median {p95:.1f}x (rounds {listed('p95_8_over_p50_1', '.1f')}; target within 8x: "
            f"{'met' if p95 <= 8 else 'not met'}); errors {errors}.")


def targets(runs: list[tuple[str, dict]], rounds: dict | None = None) -> list[str]:
    """Issue 9's load-test targets, where these runs measure them (REST 1 vs 8, REST 64 retrying at once,
    WS 16, one WS client at 512x512); with `rounds` (loadtest_suite.py's rounds.json) the 8-against-1 ratio
    over interleaved rounds too."""
    by = {(r["args"]["rest"], r["args"]["ws"], r["args"]["size"], r["args"]["retry_after"]): r for _, r in runs}
    size = "256x256"
    out = []
    one, eight = by.get((1, 0, size, "honour")), by.get((8, 0, size, "honour"))
    if one and eight:
        ratio = eight["total"]["fps"] / one["total"]["fps"]
        p95_8 = eight["total"]["latency_ms"]["p95"]
        p50_1 = one["total"]["latency_ms"]["p50"]
        out.append(f"- 8 REST clients against 1, the rows above (one run each): {ratio:.2f}x the total frames/s "
                   f"(target at least 1.5x: {'met' if ratio >= 1.5 else 'not met'}); p95 at 8 clients {f1(p95_8)} ms = "
                   f"{p95_8 / p50_1:.1f}x the one-client p50 {f1(p50_1)} ms (target within 8x: "
                   f"{'met' if p95_8 <= 8 * p50_1 else 'not met'}); errors {eight['errors']['total']}.")
    if rounds:
        out.append(ratio_rounds_text(rounds))
    storm = by.get((64, 0, size, "ignore"))
    if storm and eight:
        ratio = storm["total"]["fps"] / eight["total"]["fps"]
        out.append(f"- 64 REST clients retrying 429/503 at once: {storm['total']['fps']:.1f} good frames/s = "
                   f"{ratio:.2f}x the 8-client figure (target at least 0.8x: {'met' if ratio >= 0.8 else 'not met'}); "
                   f"{storm['errors']['total']} refusals answered" + refusal_text(storm) + "; "
                   + share_text(storm) + ".")
    ws16 = by.get((0, 16, size, "honour"))
    if ws16:
        per = [c["frames_received"] for c in ws16["clients"] if c["kind"] == "ws"]
        med = sorted(per)[len(per) // 2] if per else 0
        rts = [c["rest_to_still_ms"] for c in ws16["clients"] if c["kind"] == "ws"]
        late = [x for x in rts if x is None or x > 1000]
        out.append(f"- 16 WebSocket clients dragging: fewest frames {min(per)} against the median client's {med} "
                   f"(target at least half: {'met' if min(per) >= med / 2 else 'not met'}); still frame after the "
                   f"rest at most {f1(max((x for x in rts if x is not None), default=None))} ms, "
                   f"{len(late)} client(s) over 1 s or without one (target: every client within 1 s: "
                   f"{'met' if not late else 'not met'}).")
    bigs = sorted((r for _, r in runs if (r["args"]["rest"], r["args"]["ws"], r["args"]["size"]) == (0, 1, "512x512")),
                  key=lambda r: r["args"]["ws_hz"])
    for big in bigs:
        w = big["ws"]
        hz = big["args"]["ws_hz"]
        drag_fps = next((c["drag_fps"] for c in big["clients"] if c["kind"] == "ws"), None)
        frames_i, updates = w["frames_interactive"], w["updates_sent"]
        b = w["behind_updates"]
        every = frames_i >= 0.98 * updates
        if hz <= 60:  # the user's drag rate: every update gets its frame, none more than one behind
            ok = every and (b["max"] or 0) <= 1
            verdict = (f"target: 60 frames/s at 60 updates/s, every frame at most one update behind: "
                       f"{'met' if ok else 'not met'}")
        else:  # above the target's rate: how many frames the service can send
            ok = (drag_fps or 0) >= 60
            verdict = f"frames/s above 60: {'met' if ok else 'not met'}"
        out.append(f"- One WebSocket client dragging a 512x512 view at {f1(hz, 0)} updates/s (interactive frames at full "
                   f"size, 512x512 JPEG, ws_interactive_scale 1): {frames_i} interactive frames for {updates} updates, "
                   f"{f1(drag_fps)} frames/s while dragging; frames behind the newest update p50 / p95 / max "
                   f"{f1(b['p50'], 0)} / {f1(b['p95'], 0)} / {f1(b['max'], 0)} ({verdict}).")
    return out


def share_text(r: dict) -> str:
    """How evenly the clients were served: the fewest frames against the median client's (the busy line,
    server/app/core/busy_line.py, gives a freed place to the client that has waited longest)."""
    per = sorted(c["frames"] for c in r["clients"] if c["kind"] == "rest")
    if not per:
        return "no REST clients"
    med = per[len(per) // 2]
    return (f"frames per client fewest / median / most {per[0]} / {med} / {per[-1]} "
            f"({per[0] / med if med else 0:.2f}x the median at the fewest)")


def refusal_text(r: dict) -> str:
    rf = r.get("refusals") or {}
    if not rf.get("count"):
        return ""
    lat = rf["latency_ms"]
    return (f" ({rf['with_retry_after']} of {rf['count']} with Retry-After, each after {f1(lat['p50'])} ms at the "
            f"median, p95 {f1(lat['p95'])} ms: settings.busy_answer_delay_s holds a refusal without CPU)")


def strip_url(argv: list[str]) -> list[str]:
    out, skip = [], False
    for x in argv:
        if skip:
            skip = False
        elif x == "--url":
            skip = True
        elif not x.startswith("--url="):
            out.append(x)
    return out


def commits(runs: list[tuple[str, dict]]) -> list[str]:
    seen: list[str] = []
    for _, r in runs:
        c = (r.get("git_commit") or "?")[:10]
        if c not in seen:
            seen.append(c)
    return seen


def load_rounds(d: Path) -> dict | None:
    p = d / "rounds.json"
    return json.loads(p.read_text()) if p.exists() else None


def write_readme(d: Path, runs: list[tuple[str, dict]]) -> None:
    first = runs[0][1]
    a = first["args"]
    lines = [
        "# Load test (issue 9)",
        "",
        f"Generated by `scripts/loadtest_report.py` from the `*.json` beside it (do not edit by hand). Every run:",
        f"{a['dataset']} {a['width']}x{a['height']} {a['format']}, orbit step {a['orbit_step']:g} degrees, WebSocket "
        f"updates at {a['ws_hz']:g} Hz, Retry-After {a['retry_after']}, {first['seconds']:g} s, against one service "
        f"at P = {(first['service'].get('pool_before') or {}).get('ranks', '?')} "
        f"on a {first['machine']['cpus']}-core machine shared with the load generator (its CPU is in the last two columns). "
        "One round per row on a shared machine: rows move between reruns (the one-client REST row most), so "
        "treat the ratios between rows as indicative. The machine's 1-minute load average during these runs was "
        f"{load_range(runs)} (its 2 cores also ran other work; last column): the service's processes got the CPU "
        "in the CPU columns, and absolute figures scale with it." + steal_text(runs),
        "",
        f"Measured at commit{'s' if len(commits(runs)) > 1 else ''} {', '.join(commits(runs))}. "
        "`scripts/loadtest_suite.py` ran them all (it starts one service, `python -m app` at P = 2 with the "
        "server's own settings, on a free port, warms it with 8 REST clients for 1.5 s and 6 s idle for rank 0's "
        "calibration (`loadtest.warm_service`, not recorded), then runs these one after the other, each with "
        "`--url` of the service):",
        "",
        "```sh",
    ]
    for n, r in runs:
        lines.append(f".venv/bin/python scripts/loadtest.py {' '.join(strip_url(r['argv']))}")
    lines += ["```", "", "Best and worst:", "", *sum((extremes(runs, k) for k in ("rest", "ws", "mixed")), []), "",
              "Against issue 9's targets:", "", *targets(runs, load_rounds(d)), "",
              "Columns: latency is end to end at the client (REST: request to body; WebSocket: the update a frame "
              "shows, by its client_seq, sent to the frame received). queue / render / encode / server overhead "
              "(server minus the pool round trip) are medians of the frames' own timings (Server-Timing, or the "
              "frame header's timings_ms and server_ms). WS behind: how many updates newer than the one shown had "
              "been sent when a frame arrived, and the time between the two updates. Coalesced: updates never shown "
              "by any frame. CPU ms per frame: the CPU time the server process, the ranks together and the load test "
              "itself (REST clients on raw keep-alive HTTP/1.1, uvloop) used during the run, over the frames served.",
              "", HEADER, "|" + "---|" * HEADER.count(" | ") + "---|"]
    lines += [row(n, r) for n, r in runs]
    lines += ["", "![latency over time per run](loadtest.png)", ""]
    lines += ["Per run: `NAME.json` (every figure, every frame's time and latency), `NAME.png` (its latency over time).", ""]
    (d / "README.md").write_text("\n".join(lines))


def write_plot(d: Path, runs: list[tuple[str, dict]]) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    panels = [(n, r, k) for n, r in runs for k in ("rest", "ws") if r.get(k)]
    cols = 3
    rows = math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.8 * rows), squeeze=False, sharey=True)
    for i, (n, r, k) in enumerate(panels):
        ax = axes[i // cols][i % cols]
        b = r[k]
        lat = b["latency_ms"]
        label = "REST" if k == "rest" else "WS"
        draw({k: ax}, r, title=f"{n}: {b['clients']} {label}, {b['fps']:.0f} fr/s, p50 {f1(lat['p50'])} / "
                               f"p95 {f1(lat['p95'])} ms")
        if i % cols:
            ax.set_ylabel("")
    for j in range(len(panels), rows * cols):
        axes[j // cols][j % cols].axis("off")
    a = runs[0][1]["args"]
    ranks = (runs[0][1]["service"].get("pool_before") or {}).get("ranks", "?")
    fig.suptitle(f"scripts/loadtest.py: end-to-end latency over time per client ({a['dataset']} {a['width']}x"
                 f"{a['height']} {a['format']}, P = {ranks}; WS: dots interactive, x still frame after the rest)", fontsize=9)
    fig.tight_layout()
    fig.savefig(d / "loadtest.png", dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dir", type=Path, default=ROOT / "results/loadtest")
    args = ap.parse_args(argv)
    runs = load(args.dir)
    if not runs:
        raise SystemExit(f"no loadtest.py JSON in {args.dir}")
    write_readme(args.dir, runs)
    write_plot(args.dir, runs)
    print(f"wrote {args.dir / 'README.md'} and {args.dir / 'loadtest.png'} from {len(runs)} runs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
