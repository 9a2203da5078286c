"""Golden outputs of logloc's commands on small synthetic logs, as a JSON of digests.

Recorded before the stage redesign (issue 15) from the commands as they were, so that the
redesigned stages are compared with what the old code wrote and not only with themselves.
``tests/test_golden.py`` regenerates the logs (``logloc synth`` is byte-deterministic),
reruns the commands and compares with ``tests/data/golden.json``:

- pose files byte for byte (sha256);
- MCAP outputs message for message: per message its topic, schema, log time and the
  sha256 of its raw (CDR) bytes, in file order; attachments by sha256;
- metadata records without what names a place or a time on this machine (paths,
  logloc_version);
- ``evaluate --json`` as printed; each command's summary line with the folder replaced (and speeds left out).

A change to an output that is meant (a new field in a message, a new map channel) makes
the test fail by design: regenerate with ``python -m tests.golden_outputs --write`` and
say in the commit which output changed and why.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import re
import sys
from pathlib import Path
from typing import Any

GOLDEN = Path(__file__).resolve().parent / "data" / "golden.json"
SYNTH = ["--frames", "16", "--width", "64", "--height", "48", "--conditions", "sunny,night", "--seed", "3"]
# metadata keys that name a place or a version of this machine, not the output's content
_VOLATILE_KEYS = {"logloc_version", "checkpoint"}


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def mcap_digest(path: Path) -> dict[str, Any]:
    """Messages in file order (topic, schema, log time, sha256 of the raw bytes), metadata
    without paths and versions, attachments by sha256."""
    from mcap.reader import make_reader

    with path.open("rb") as f:
        reader = make_reader(f)
        messages = [[c.topic, s.name if s else "", m.log_time, _sha(bytes(m.data))[:16]]
                    for s, c, m in reader.iter_messages(log_time_order=False)]
        metadata = {m.name: _stable_metadata(dict(m.metadata)) for m in reader.iter_metadata()}
        attachments = {a.name: _sha(bytes(a.data)) for a in reader.iter_attachments()}
    return {"messages": messages, "metadata": metadata, "attachments": attachments}


def _stable_metadata(meta: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in sorted(meta.items()):
        if k in _VOLATILE_KEYS:
            continue
        if k == "sources":
            srcs = json.loads(v)
            # the map names its source logs by absolute path (and their sha256); keep the hash
            out[k] = [s.get("sha256") if isinstance(s, dict) else Path(s).name for s in srcs]
            continue
        out[k] = v
    return out


# evaluate --json keys added after the golden was recorded (issue 30: evo-style APE
# statistics; tests/evaluation/test_ape.py checks them against evo)
_ADDED_EVALUATE_KEYS = ("ape", "ape_per_log")


def comparable_evaluation(out: dict[str, Any]) -> dict[str, Any]:
    """An ``evaluate --json`` dict as the golden compares it: without the keys added since it
    was recorded, floats to 12 significant digits (numpy's arccos differs in the last bit
    between CPUs with and without AVX-512)."""

    def norm(v: Any) -> Any:
        if isinstance(v, float):
            return float(f"{v:.12g}")
        if isinstance(v, dict):
            return {k: norm(x) for k, x in v.items()}
        if isinstance(v, list):
            return [norm(x) for x in v]
        return v

    return norm({k: v for k, v in out.items() if k not in _ADDED_EVALUATE_KEYS})


def _cli(argv: list[str], root: Path) -> str:
    """Run the logloc command in this process; its stdout with ``root`` replaced by <tmp>."""
    from logloc.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(argv)
    if code != 0:
        raise RuntimeError(f"logloc {' '.join(argv)} exited {code}")
    # a speed is not an output
    return re.sub(r"[0-9.]+ images/s", "N images/s", buf.getvalue().replace(str(root), "<tmp>"))


def generate(root: Path) -> dict[str, Any]:
    """Write the logs and every output into ``root``; return their digests."""
    root.mkdir(parents=True, exist_ok=True)
    logs = root / "logs"
    _cli(["-q", "synth", str(logs), *SYNTH], root)
    mp, sunny, night = logs / "map_overcast.mcap", logs / "query_sunny.mcap", logs / "query_night.mcap"
    out = root / "out"
    out.mkdir(exist_ok=True)
    stdout: dict[str, str] = {}
    runs: dict[str, list[str]] = {
        "build-map": ["build-map", str(mp), "-o", str(out / "map.mcap"), "--method", "thumbnail"],
        "build-map-tf": ["build-map", str(mp), "-o", str(out / "map_tf.mcap"), "--method", "thumbnail",
                         "--world-frame", "world", "--every-n", "2"],
        "describe": ["describe", str(sunny), "-o", str(out / "desc.mcap"), "--method", "thumbnail"],
        "describe-map": ["describe", str(night), "-o", str(out / "desc_map.mcap"), "--map", str(out / "map.mcap")],
        "localize-vl": ["localize", str(sunny), str(night), "--map", str(out / "map.mcap"),
                        "-o", str(out / "loc.mcap"), "--poses", str(out / "poses.txt")],
        "localize-tum": ["localize", str(sunny), "--map", str(out / "map.mcap"), "-o", str(out / "loc_tum.mcap"),
                         "--poses", str(out / "poses_tum.txt"), "--pose-format", "tum", "--top-k", "3"],
        "localize-seq": ["localize", str(sunny), "--map", str(out / "map.mcap"), "-o", str(out / "loc_seq.mcap"),
                         "--poses", str(out / "poses_seq.txt"), "--sequence", "4"],
        "localize-seq2": ["localize", str(night), "--map", str(out / "map.mcap"), "-o", str(out / "loc_seq2.mcap"),
                          "--poses", str(out / "poses_seq2.txt"), "--sequence", "3", "--two-sided",
                          "--pose-from", "ewb"],
        "segment": ["segment", str(sunny), "-o", str(out / "seg.mcap"), "--threads", "1"],
    }
    for name, argv in runs.items():
        stdout[name] = _cli(["-q", *argv], root)
    evaluations = {
        "evaluate-vl": _cli(["-q", "evaluate", str(out / "poses.txt"), "--gt", str(sunny), "--gt", str(night),
                             "--localized", str(out / "loc.mcap"), "--json"], root),
        "evaluate-tum": _cli(["-q", "evaluate", str(out / "poses_tum.txt"), "--gt", str(sunny), "--json"], root),
    }
    files = {
        p.name: mcap_digest(p) if p.suffix == ".mcap" else {"sha256": _sha(p.read_bytes())}
        for p in sorted(out.iterdir()) if p.is_file()
    }
    return {
        "synth": SYNTH,
        "stdout": stdout,
        "evaluate": {k: comparable_evaluation(json.loads(v)) for k, v in evaluations.items()},
        "files": files,
    }


def main(argv: list[str] | None = None) -> int:
    import tempfile

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help=f"write {GOLDEN.relative_to(GOLDEN.parents[2])}")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        data = generate(Path(tmp))
    text = json.dumps(data, indent=1, sort_keys=True) + "\n"
    if args.write:
        GOLDEN.parent.mkdir(parents=True, exist_ok=True)
        GOLDEN.write_text(text, encoding="utf-8")
        print(GOLDEN)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
