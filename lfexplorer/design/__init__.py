"""The best gains with a guarantee: :func:`design` (the search, in :mod:`.search`) and what it
returns (:mod:`.results`)."""

from .results import DesignIterate, DesignResult, DesignStatus
from .search import DEFAULT_OVER, design

__all__ = ["DEFAULT_OVER", "DesignIterate", "DesignResult", "DesignStatus", "design"]
