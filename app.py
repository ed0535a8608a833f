"""``panel serve app.py --warm``: the lfexplorer dashboard on the paper's scenario.

``--warm`` runs this file once when the server starts: the paper's bound and study are then
computed (or read from the cache) before the first page opens.
"""

import logging

from lfexplorer.dashboard import serve_page, warm_up

# What each session does and when (values changed, bound and study shown) in the server's log.
if not logging.getLogger("lfexplorer").handlers:
    handler = logging.StreamHandler()
    handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(message)s"))
    logging.getLogger("lfexplorer").addHandler(handler)
    logging.getLogger("lfexplorer").setLevel(logging.INFO)

warm_up()
serve_page().servable(title="lfexplorer")
