"""The paper's published figures (its Tables 1-4 and scalar results, copied as CSV) and our reproduction of them."""

from rig.paper._reference import reference_table
from rig.paper._reproduce import reproduce

__all__ = ["reference_table", "reproduce"]
