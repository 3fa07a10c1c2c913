"""MkDocs hook: Sphinx cross-reference roles in docstrings, rendered as plain code.

Some docstrings use reStructuredText roles inside Google-style sections (``:class:`Task```,
``:meth:`~Stack.add```). mkdocstrings renders them as the role's name followed by the code
(``:class:<code>Task</code>``); this hook drops the role name and, as Sphinx does, shortens a
``~``-prefixed target to its last component.
"""

from __future__ import annotations

import re

_ROLE = re.compile(r":(?:py:)?(?:mod|class|func|meth|attr|data|exc|obj|const):(?=<code>)")
_TILDE = re.compile(r"<code>~(?:[\w]+\.)*([\w]+)(\(\))?</code>")


def clean(html: str) -> str:
    """``html`` without role names before code spans, ``~a.b.C`` shown as ``C``."""
    return _TILDE.sub(r"<code>\1\2</code>", _ROLE.sub("", html))


def on_page_content(html: str, page, config, files) -> str:
    return clean(html)
