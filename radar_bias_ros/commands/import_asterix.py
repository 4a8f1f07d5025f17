"""`radar-bias import-asterix FILE --config F --out BAG`: an ASTERIX recording → a rosbag2 bag.

FILE is a pcap (UDP datagrams of CAT048/CAT034) or a raw ASTERIX file (data blocks back to
back). Every CHUNK datagrams give one RadarPlotArray per radar on --topic, logged at the
newest capture time of the chunk (raw files: at the newest plot's stamp), the messages
asterix_bridge publishes live from a burst, so `radar-bias estimate BAG --config F` works on it. Plot stamps are I048/140 on the
date of the pcap capture time, or on --date (required for raw files).

CAT021 (ADS-B) reports become ReferencePlotArray messages on --reference-topic (one per chunk)
when reference sources are configured (`reference_ids` in the file, or --reference-id); their
SAC/SIC map (`reference_source_map` or --reference-source) and the CAT021 edition
(`cat021_edition` or --cat021-edition) come from the file unless given here.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

CHUNK = 200  # datagrams per conversion (and per RadarPlotArray of each radar)

HELP = "convert an ASTERIX CAT048 recording (pcap or raw) into a rosbag2 bag of RadarPlotArray"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path, help="pcap or raw ASTERIX recording")
    p.add_argument("--config", required=True, type=Path, help="network parameter file (radars with sac/sic)")
    p.add_argument("--out", required=True, type=Path, help="bag directory to create")
    p.add_argument("--date", default="", help="UTC date YYYY-MM-DD of the records [default: pcap capture date]")
    p.add_argument("--topic", default="radar_plots", help="plot topic [default radar_plots]")
    p.add_argument("--default-altitude", type=float, default=None,
                   help="target height [m] for plots without a valid flight level [default: skip them]")
    p.add_argument("--no-dedupe", action="store_true", help="keep records repeated by redundant feeds")
    p.add_argument("--port", type=int, action="append", default=None,
                   help="pcap: keep only datagrams to this UDP port (repeatable)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing bag directory")
    p.add_argument("--json", action="store_true", help="print the counts as one JSON object")
    p.add_argument("--reference-id", action="append", default=None,
                   help="reference source id of CAT021 reports (repeatable) [default: reference_ids of the file]")
    p.add_argument("--reference-source", action="append", default=None, metavar="SAC/SIC=ID",
                   help="CAT021 source → reference id [default: reference_source_map; one id = every source]")
    p.add_argument("--reference-topic", default=None,
                   help="ReferencePlotArray topic [default: first of reference_topics, else adsb/plots]")
    p.add_argument("--cat021-edition", default=None, choices=("2", "0.26"),
                   help="CAT021 edition of the recording [default: cat021_edition of the file, else 2]")


def run(args: argparse.Namespace) -> int:
    from ..cli import UserError
    from ..io import asterix as ax
    from ..io.bag import BagWriter
    from ..io.config import load_config
    from ..io.names import check_topic

    check_topic(args.topic, "--topic")
    cfg = load_config(args.config)
    refs = _references(cfg, args)
    if not cfg.sources and refs is None:
        raise UserError(f"{args.config}: no radar has an ASTERIX source (sac, sic)")
    if not args.file.is_file():
        raise UserError(f"{args.file}: {'not a regular file' if args.file.exists() else 'no such file'}")
    if args.default_altitude is not None and not -500.0 <= args.default_altitude <= 2e4:  # NaN fails too
        raise UserError(f"--default-altitude must be in [-500, 20000] m, got {args.default_altitude}")
    date = ax.parse_date(args.date)
    if date is None and not ax.is_pcap(args.file):
        raise UserError(f"{args.file}: a raw ASTERIX file has no capture time: give --date YYYY-MM-DD")
    pipe = ax.AsterixToPlots(cfg.network, ax.geometry_from_config(cfg), cfg.sources, date=date,
                             default_altitude=args.default_altitude, dedupe=not args.no_dedupe)
    reading: Counter = Counter()
    # the bag appears only when complete (io.staging): a failure part-way leaves nothing
    with BagWriter(args.out, overwrite=args.overwrite, custom_data={"source": f"asterix:{args.file.name}"}) as writer:
        messages = _convert(args, cfg, pipe, refs, writer, reading)
        report = _report(args, pipe, refs, reading, messages)
        if not messages:
            cat021, what = "", "no plot for the configured radars"
            if refs is not None:
                cat021 = f"; {report['cat021_records']} CAT021 records, skipped {report['skipped_cat021']}"
                what += " and no reference report"
            raise UserError(f"{args.file}: {what} "
                            f"({report['cat048_records']} CAT048 records; skipped {report['skipped']}{cat021})")
    if args.json:
        print(json.dumps(report))
    else:
        _print_report(report, args.out, refs)
    return 0


def _convert(args, cfg, pipe, refs, writer, reading: Counter) -> int:
    """Every wanted datagram of the recording into the bag, CHUNK at a time: one RadarPlotArray
    per radar and one ReferencePlotArray per chunk, logged at the chunk's newest capture time
    (the newest plot or report without one); returns the messages written."""
    from ..io import asterix as ax

    messages = 0
    wanted = (d for d in ax.read_recording(args.file, reading) if _wanted(d, args.port, reading))
    for chunk in ax.chunked(wanted, CHUNK):
        blocks: list | None = [] if refs is not None else None
        batch = pipe.process_many(chunk, blocks)
        captured = [d.capture_time for d in chunk if d.capture_time is not None]
        reports = refs[0].process_blocks(blocks) if refs is not None else None
        if reports is not None and len(reports):
            log_time = max(captured) if captured else float(reports.time.max())
            writer.write_references(refs[1], int(round(log_time * 1e9)), reports)
            messages += 1
        for _, part in ax.split_by_radar(batch):
            log_time = max(captured) if captured else float(part.time.max())
            writer.write_plot_batch(args.topic, int(round(log_time * 1e9)), part, cfg.network)
            messages += 1
    return messages


def _report(args, pipe, refs, reading: Counter, messages: int) -> dict:
    """The --json report: plots, messages, records and datagrams read, skip reasons (CAT021's too)."""
    from ..io import asterix as ax
    from ..io import cat021 as c21

    counts = Counter(pipe.counts)
    counts.update(reading)
    report = {"plots": int(counts["plots"]), "messages": messages,
              "cat048_records": int(counts["cat048_records"]), "datagrams": int(counts["datagrams"]),
              "skipped": ax.skipped(counts), "out": str(args.out)}
    if refs is not None:
        rc = refs[0].counts
        report.update({"references": int(rc["references"]), "cat021_records": int(rc["cat021_records"]),
                       "skipped_cat021": c21.skipped(rc)})
    return report


def _print_report(report: dict, out, refs) -> None:
    skipped = ", ".join(f"{k} {v}" for k, v in report["skipped"].items()) or "none"
    print(f"wrote {report['plots']} plots in {report['messages']} messages to {out} "
          f"({report['cat048_records']} CAT048 records; skipped: {skipped})")
    if refs is not None:
        skipped21 = ", ".join(f"{k} {v}" for k, v in report["skipped_cat021"].items()) or "none"
        print(f"wrote {report['references']} reference reports on {refs[1]} "
              f"({report['cat021_records']} CAT021 records; skipped: {skipped21})")


def _references(cfg, args):
    """(Cat021ToReferences, topic) when reference sources are configured, else None."""
    from ..cli import UserError
    from ..io import asterix as ax
    from ..io import cat021 as c21

    params = cfg.parameters or {}
    ids = args.reference_id or [str(r) for r in params.get("reference_ids") or [] if r]
    if not ids:
        return None
    entries = args.reference_source or [str(e) for e in params.get("reference_source_map") or []]
    topics = [str(t) for t in params.get("reference_topics") or [] if t]
    topic = args.reference_topic or (topics[0] if topics else "adsb/plots")
    edition = args.cat021_edition or str(params.get("cat021_edition", "2"))
    try:
        pipe = c21.Cat021ToReferences(ax.geometry_from_config(cfg), c21.parse_reference_map(entries, ids),
                                      edition, date=ax.parse_date(args.date), dedupe=not args.no_dedupe)
    except ValueError as exc:
        raise UserError(f"{args.config}: {exc}") from None
    return pipe, topic


def _wanted(datagram, ports: list[int] | None, counts: Counter) -> bool:
    if ports and datagram.port not in ports:
        counts["other_port"] += 1
        return False
    return True
