"""Old private name of ``logloc.io.cdr`` (public now: other packages read messages through
it); kept so that modules and tests importing ``logloc.io._cdr`` keep working."""

from logloc.io.cdr import *  # noqa: F403
