"""Matplotlib figures, one module per concept.  Every function returns a Figure and never
calls ``plt.show``; the Agg backend is used when no display is set."""

import matplotlib

if matplotlib.get_backend().lower() not in ("agg", "module://matplotlib_inline.backend_inline"):
    try:
        matplotlib.use("Agg")
    except Exception:  # pragma: no cover - an interactive session already chose a backend
        pass
