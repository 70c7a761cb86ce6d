"""The one base of every error a user can act on (bad input, bad parameters, a missing model).

The ``endocausal`` command reports any of them once, as ``error: <message>`` with exit
status 1 and no traceback (``endocausal --debug`` shows it). Each subclass also derives from
the built-in exception it refines (``ValueError``, ``RuntimeError``, ...), so callers that
catch those keep working. It lives in ``schemas`` so that every layer, the annotation-format
code included, can raise one without importing the pipeline.
"""

from __future__ import annotations


class EndoCausalError(Exception):
    """An error whose message says what is wrong and where (file, episode, frame)."""
