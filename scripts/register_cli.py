#!/usr/bin/env python3
"""Register of issued certificates: list it, verify a certificate PDF against it.

Usage (from the repository root)::

    .venv/bin/python scripts/register_cli.py list [--lot L] [--serial S] [--current]
        [--verifications]
    .venv/bin/python scripts/register_cli.py verify results/LDEMO-001/AL15-00001/certificate.pdf

The register is found as the pipeline finds it: ``register.path`` of the
configuration (default ``config/config.yaml``), relative paths taken under the
results root (``--results``, default the configuration's ``results``).
``--register PATH_OR_URL`` names it directly.

``verify`` exits 0 when every PDF given is registered, byte-identical to the
registered file, carries the registered results (content hash of the
embedded results.json), has the registered revision, carries a valid PAdES
signature by the signer certificate recorded in results.json when that says
"signed" (an unsigned draft is reported as such), and is neither superseded nor
withdrawn (its serial rejected on a later run); 1 otherwise.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from accelcal.issuance import register as reg

ROOT = Path(__file__).resolve().parents[1]


def locate(args):
    """Register location from the arguments (path or URL)."""
    if args.register:
        return args.register
    import yaml

    cfg_path = Path(args.config)
    cfg = yaml.safe_load(cfg_path.read_text()) if cfg_path.exists() else {}
    results = args.results or cfg.get("results", "results")
    return reg.register_location(cfg, results)


def cmd_list(r, args):
    rows = r.entries(lot=args.lot, serial=args.serial, current_only=args.current)
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    cols = ("certificate_id", "revision", "issue_date", "status", "supersedes",
            "content_sha256")
    def status(e):
        if e["superseded_by"] is not None:
            return f"superseded by {e['superseded_by']}"
        return f"WITHDRAWN {e['withdrawn_utc']}" if e.get("withdrawn_utc") else "current"

    table = [{**e, "status": status(e),
              "supersedes": e["supersedes"] or "",
              "content_sha256": e["content_sha256"][:16]} for e in rows]
    w = {c: max([len(c)] + [len(str(t[c])) for t in table]) for c in cols}
    print("  ".join(c.ljust(w[c]) for c in cols))
    for t in table:
        print("  ".join(str(t[c]).ljust(w[c]) for c in cols))
    print(f"{len(rows)} entries")
    if args.verifications:
        ver = [v for v in r.verifications() if v["certificate_id"] in
               {e["certificate_id"] for e in rows}]
        print()
        print("re-verified (same statement) with:")
        for v in ver:
            print(f"  {v['certificate_id']}  {v['software_version']}  code "
                  f"{v['code_sha256'][:16]}  {v['recorded_utc']}")
        print(f"{len(ver)} verifications")
    return 0


def cmd_verify(r, args):
    ok_all = True
    for p in args.pdf:
        out = r.verify_pdf(Path(p))
        ok_all &= out["ok"]
        draft = any(c["check"] == "signature" and c["detail"].startswith("no signature")
                    for c in out["checks"])
        print(f"{p}: {'VALID' if out['ok'] else 'NOT VALID'}"
              + (f" ({out['certificate_id']})" if out["certificate_id"] else "")
              + (" UNSIGNED DRAFT" if draft else ""))
        for c in out["checks"]:
            print(f"  [{'ok' if c['ok'] else 'FAIL'}] {c['check']}: {c['detail']}")
    return 0 if ok_all else 1


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=str(ROOT / "config" / "config.yaml"))
    ap.add_argument("--results", help="results root (default: the config's results)")
    ap.add_argument("--register", help="register path or URL (overrides config)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("list", help="list the issued certificates")
    p.add_argument("--lot")
    p.add_argument("--serial")
    p.add_argument("--current", action="store_true",
                   help="only entries not superseded (withdrawn ones included, marked)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--verifications", action="store_true",
                   help="also list the software versions that re-verified each certificate")
    p = sub.add_parser("verify", help="verify certificate PDFs against the register")
    p.add_argument("pdf", nargs="+")
    args = ap.parse_args(argv)
    loc = locate(args)
    kind, target = reg.parse_location(loc)
    if kind == "sqlite" and not Path(target).exists():
        print(f"no register at {target}", file=sys.stderr)
        return 2
    with reg.Register(loc) as r:
        return cmd_list(r, args) if args.cmd == "list" else cmd_verify(r, args)


if __name__ == "__main__":
    sys.exit(main())
