"""``panel serve app.py``: until the formation dashboard lands, a page with the analysis of the
built-in example loop (bound, nominal gain, runtime)."""

import panel as pn

import lfexplorer as lf
from lfexplorer.examples import actuator_delay_loop

result = lf.worst_case_gain(actuator_delay_loop(), 10.0)
pn.Column(
    "# lfexplorer — built-in example loop",
    pn.pane.Markdown(
        f"""
| quantity | value |
|---|---|
| guaranteed upper bound on ‖p(T)‖ for ‖d‖₂ ≤ 1 | **{result.gamma:.4f} m** |
| nominal gain (no uncertainty) | {result.nominal_gamma:.4f} m |
| status | {result.status.value} |
| runtime | {result.elapsed:.2f} s ({result.riccati_solves} Riccati solves) |

{result.message}
"""
    ),
).servable(title="lfexplorer")
