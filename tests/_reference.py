"""Where the spec's independent reference values are: ``shared/spec`` beside the checkout (as CI
lays it out), else the copy in ``tests/data`` (taken from the same file, for checkouts without it)."""

from pathlib import Path

_BESIDE = Path(__file__).resolve().parents[2] / "shared" / "spec" / "reference-values.json"
REFERENCE = _BESIDE if _BESIDE.exists() else Path(__file__).resolve().parent / "data" / "reference-values.json"
