"""MkDocs hook: Sphinx cross-reference roles in docstrings become links of the API reference.

The docstrings use roles such as ``:class:`~rift_env.config.EnvConfig``` (readable in ``help()`` and
in editors). Rendered as Markdown they would show the role literally; this hook turns each into a
cross-reference that mkdocs-autorefs resolves when the object is documented on the site (plain code
otherwise). A leading ``~`` shows the last component of the name only, as in Sphinx.
"""

from __future__ import annotations

import html
import re

ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|data|attr|exc|obj|const):<code>(~?)([\w.]+)</code>")


def _reference(match: re.Match) -> str:
    short, name = match.group(1), match.group(2)
    title = name.rsplit(".", 1)[-1] if short else name
    if "." not in name:  # a name relative to the docstring's object: no identifier to resolve
        return f"<code>{html.escape(title)}</code>"
    return f'<autoref identifier="{html.escape(name)}" optional><code>{html.escape(title)}</code></autoref>'


def on_page_content(html_text: str, **kwargs) -> str:
    return ROLE.sub(_reference, html_text)
