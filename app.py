"""``panel serve app.py``: the lfexplorer dashboard on the paper's scenario."""

from lfexplorer.dashboard import app

app().servable(title="lfexplorer")
