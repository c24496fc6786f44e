"""Advisory policies: baselines, SB3 training and evaluation rollouts.

:func:`load_advisor` reads a trained advisor (``scripts/personalise.py``'s folder or an SB3
zip) as an object with SB3's ``predict`` and its ``action_mode``.
"""

from agents.common.advisors import load_advisor

__all__ = ["load_advisor"]
