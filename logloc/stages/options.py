"""The old home of logloc.options, kept while logloc/stages/build_map.py still imports it from here."""

from logloc.options import *  # noqa: F403
from logloc.options import __all__  # noqa: F401
