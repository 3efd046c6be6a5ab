"""A window as its robot would have sent it ``dt`` seconds later (the tests' one helper
for moving a window's clock)."""

from __future__ import annotations

from pgg.schemas import Window


def later(window: Window, dt: float) -> Window:
    """``window`` with its span and every frame time ``dt`` s later."""
    return window.model_copy(update={
        "t_start_s": window.t_start_s + dt, "t_end_s": window.t_end_s + dt,
        "frames": [f.model_copy(update={"t_s": f.t_s + dt}) for f in window.frames]})
