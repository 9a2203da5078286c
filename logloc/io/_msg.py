"""Old private name of ``logloc.io.msg`` (public now: other packages read messages through
it); kept so that modules and tests importing ``logloc.io._msg`` keep working."""

from logloc.io.msg import *  # noqa: F403
