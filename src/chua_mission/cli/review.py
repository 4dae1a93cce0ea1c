"""``chua-mission review``: draw a flight log directory as one self-contained HTML page."""

from __future__ import annotations

import argparse

from chua_mission.cli.paths import check_output_file


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "review", help="draw a flight log (fly, demo, agent) as one self-contained HTML page",
        description="Read a log directory that fly, demo or agent wrote and write one HTML "
        "page with its figures embedded (it opens offline in any browser) and the PNGs "
        "beside it: the tracks, the formation and shape errors, the reference and the rate, "
        "commanded against measured, the timeline with each link's health, the flight "
        "against the ideal run (demo), and a headline table. A partial log (a crash) is "
        "drawn as far as it goes.")
    p.add_argument("log_dir", metavar="LOGDIR", help="the flight's log directory")
    p.add_argument("--out", default=None, metavar="FILE.html",
                   help="the page (default LOGDIR/review.html); the PNGs go beside it as "
                   "<name>-<figure>.png")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_output_file(args.out, "--out")
    print(draw(args.log_dir, args.out))
    return 0


def draw(log_dir, out=None) -> str:
    """Write the page; the lines to print (page, figures, what was not drawn)."""
    from chua_mission.report.page import write_review

    r = write_review(log_dir, out)
    lines = [f"review of {log_dir} ({r.status}): {r.html}",
             f"  figures: {', '.join(p.name for p in r.figures.values())}"]
    lines += [f"  not drawn: {k} ({why})" for k, why in r.skipped.items()]
    lines.append(f"  read {r.seconds['read']:.2f} s, drawn {r.seconds['draw']:.2f} s")
    return "\n".join(lines)


def hint(log_dir) -> str:
    """What `fly` and `demo` print at the end."""
    import shlex

    return f"review it: chua-mission review {shlex.quote(str(log_dir))}"


def add_review_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--review", action="store_true",
                   help="draw the log as a review page at the end (chua-mission review)")


def after_flight(log_dir, draw_now: bool) -> None:
    """End of `fly` / `demo`: draw the review page (--review) or print how to."""
    from chua_mission.errors import ChuaMissionError

    if not draw_now:
        print(hint(log_dir))
        return
    try:
        print(draw(log_dir))
    except ChuaMissionError as exc:  # the flight's own exit code stands
        print(f"review: error: {exc}")
