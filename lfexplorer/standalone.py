"""Standalone HTML: a Panel layout saved as one document with every script and stylesheet inline
(Bokeh's and Panel's, with the stylesheets Panel's ``save`` still links to its CDN replaced by
the installed files), so that a report or a replay opens offline.
"""

from __future__ import annotations

import base64
import io
import re
from pathlib import Path

import panel as pn
from bokeh.resources import INLINE
from panel.io.resources import set_resource_mode


def standalone_html(layout, title: str) -> str:
    """``layout`` as one HTML document with every script and stylesheet inline."""
    buffer = io.StringIO()
    with set_resource_mode("inline"):
        layout.save(buffer, resources=INLINE, title=title)
    return _inline_panel_stylesheets(buffer.getvalue())


_PANEL_CDN = re.compile(
    r"https://cdn\.holoviz\.org/panel/[^/\"']+/dist/([^\"'?\s]+)(\?v=[^\"'\s]*)?"
)


def _inline_panel_stylesheets(html: str) -> str:
    """Replace the links to Panel's CDN that ``save`` leaves in the document (Panel issues
    #6759, #7073) by ``data:`` URIs of the same files shipped with the installed Panel."""
    dist = Path(pn.__file__).parent / "dist"

    def local(match):
        path = dist / match.group(1)
        if not path.is_file():
            return match.group(0)
        encoded = base64.b64encode(path.read_bytes()).decode("ascii")
        return f"data:text/css;base64,{encoded}"

    return _PANEL_CDN.sub(local, html)
