"""The Panel dashboard: ``lf.dashboard.app()`` in a notebook, ``panel serve app.py`` in a
browser. The state (:class:`DashboardState`, module ``state``) imports no Panel; the views
(module ``views``) are thin and are imported only when asked for."""

from .jobs import warm_up
from .state import DashboardState

__all__ = ["Dashboard", "DashboardState", "app", "report_html", "serve_page", "warm_up"]


def __getattr__(name):
    if name in ("Dashboard", "app", "report_html", "serve_page"):
        from . import views  # noqa: PLC0415 (Panel is imported only with the views)

        return getattr(views, name)
    raise AttributeError(f"module 'lfexplorer.dashboard' has no attribute {name!r}")
