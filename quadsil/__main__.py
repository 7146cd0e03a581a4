from quadsil.cli import entry

raise SystemExit(entry())
