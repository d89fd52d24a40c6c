"""The product's exception hierarchy: every error ShapeSense raises on purpose is a ShapeSenseError.

An application catches ShapeSenseError to catch them all, or one class for one failure; each also keeps
the built-in base it always had (ValueError, OSError, RuntimeError), so older `except` clauses still work.
The classes live beside the code that raises them; the table in host/README.md ("Errors") lists them,
and tests/test_errors.py checks that every exception class in the tree derives from this one.
"""

from __future__ import annotations


class ShapeSenseError(Exception):
    """The base of every error the product raises on purpose."""
