"""``panel serve app.py --warm``: the lfexplorer dashboard on the paper's scenario.

``--warm`` runs this file once when the server starts: the paper's bound and study are then
computed (or read from the cache) before the first page opens.
"""

import logging
import os

from lfexplorer.dashboard import serve_page, warm_up

# What each session does and when (values changed, bound and study shown) in the server's log;
# LFEXPLORER_LOG_LEVEL=DEBUG adds each redraw's time.
log = logging.getLogger("lfexplorer")
if not log.handlers:
    handler = logging.StreamHandler()
    handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(message)s"))
    log.addHandler(handler)
    levels = ("DEBUG", "INFO", "WARNING", "ERROR")
    wanted = os.environ.get("LFEXPLORER_LOG_LEVEL", "INFO").upper()
    log.setLevel(wanted if wanted in levels else "INFO")
    log.propagate = False  # the server's root handler would print every line a second time
    if wanted not in levels:
        log.warning(
            "LFEXPLORER_LOG_LEVEL=%r is not one of %s: logging at INFO",
            os.environ["LFEXPLORER_LOG_LEVEL"],
            ", ".join(levels),
        )

warm_up()
serve_page().servable(title="lfexplorer")
