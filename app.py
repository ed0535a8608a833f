"""``panel serve app.py --warm``: the lfexplorer dashboard on the paper's scenario.

``--warm`` runs this file once when the server starts: the paper's bound and study are then
computed (or read from the cache) before the first page opens.
"""

from lfexplorer.dashboard import serve_page, warm_up

warm_up()
serve_page().servable(title="lfexplorer")
