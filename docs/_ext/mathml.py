"""Render the documentation's math as MathML at build time, so that pages need no script.

Sphinx's default renderer (MathJax) loads its script from a CDN when a page is opened; this
one converts the LaTeX of each ``math`` node with docutils' own LaTeX-to-MathML converter,
which every current browser displays natively. A formula the converter cannot read fails
the build (``-W``) with the formula in the warning, rather than showing raw TeX.
"""

from __future__ import annotations

from docutils import nodes
from docutils.utils.math import latex2mathml
from sphinx.application import Sphinx
from sphinx.util import logging

try:
    from docutils.utils.math import MathError
except ImportError:  # docutils < 0.21 raises SyntaxError only
    MathError = SyntaxError

logger = logging.getLogger(__name__)


def _convert(translator, node: nodes.Element, latex: str, *, block: bool) -> str:
    try:
        return latex2mathml.tex2mathml(latex, as_block=block)
    except (MathError, SyntaxError) as error:
        logger.warning("math not converted to MathML (%s): %s", error, latex, location=node)
        return f"<code>{translator.encode(latex)}</code>"


def _visit_inline(translator, node: nodes.math) -> None:
    translator.body.append(_convert(translator, node, node.astext(), block=False))
    raise nodes.SkipNode


def _visit_block(translator, node: nodes.math_block) -> None:
    mathml = _convert(translator, node, node.astext(), block=True)
    label = node.get("label")
    number = node.get("number")
    anchor = f' id="{node["ids"][0]}"' if node.get("ids") else ""
    translator.body.append(f'<div class="math-block"{anchor}>')
    if label and number is not None:
        translator.body.append(f'<span class="eqno">({number})</span>')
    translator.body.append(mathml + "</div>\n")
    raise nodes.SkipNode


def setup(app: Sphinx) -> dict:
    app.add_html_math_renderer("mathml", (_visit_inline, None), (_visit_block, None))
    return {"parallel_read_safe": True, "parallel_write_safe": True}
