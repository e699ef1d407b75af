"""Text from a file, a device or a command line, made safe to show a person.

Such text is data. Printed as it is, it can act on what the reader sees: ``[/]`` is rich
markup (and crashes rich's parser), ``[red]OK[/red]`` recolours a verdict, ``\\x1b[2J``
clears the terminal, ``\\r`` overwrites the start of a line, a bidi override (U+202E)
reverses what follows, and a label of a million characters stalls a table or a figure.

The one rule: every such string goes through :func:`clean` (plain text: click.echo, logs,
figure titles) or :func:`markup` (into a rich markup string: console.print, tables,
progress descriptions) before it is printed. Control characters are shown escaped
(``\\x1b``, ``\\r``, ``\\u202e``), never passed on; text longer than the limit is shortened
with a marker that says how long it was. JSON output does not go through here: json
already escapes control characters, and data there must stay exact.

This module imports nothing heavy (rich only inside :func:`markup`), so every layer can use it.
"""

from __future__ import annotations

import re
import unicodedata

#: a value in a table cell or a line (a label, a file name, a sensor type)
MAX_CHARS = 200
#: a whole message (an error with its hint, a validate finding)
MAX_MESSAGE_CHARS = 2000

#: characters that reorder or hide the text around them (bidi embeddings, overrides,
#: isolates and marks), shown escaped although unicodedata calls them format characters
_BIDI = frozenset("\u061c\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")
#: categories shown escaped: controls (C0, DEL, C1), surrogates, line/paragraph separators
_CATEGORIES = frozenset(("Cc", "Cs", "Zl", "Zp"))


def is_unsafe(ch: str) -> bool:
    """Whether ``ch`` acts on a terminal or on the text around it rather than showing itself."""
    return ch in _BIDI or unicodedata.category(ch) in _CATEGORIES


def unsafe_char(text: str) -> str | None:
    """The first character of ``text`` that :func:`is_unsafe`, else None.

    The rule for names that end up in file names and on every screen (a label, an operator,
    a session id): they may hold none of these.
    """
    return next((c for c in text if is_unsafe(c)), None)


_NAMED = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}


def _escaped(ch: str) -> str:
    if ch in _NAMED:
        return _NAMED[ch]
    o = ord(ch)
    if o < 0x100:
        return f"\\x{o:02x}"
    if o < 0x10000:
        return f"\\u{o:04x}"
    return f"\\U{o:08x}"


def clean(text, max_chars: int = MAX_CHARS) -> str:
    """``text`` (anything; ``str()`` is taken) as plain text a terminal shows as it is.

    Control characters, surrogates, line separators and bidi controls become escapes
    (``\\x1b``, ``\\n``, ``\\u202e``); longer than ``max_chars`` characters, the text is cut
    there and ends in ``... (N characters)``. The cost is bounded by ``max_chars``, whatever
    the length of ``text``.
    """
    s = text if isinstance(text, str) else str(text)
    n = len(s)
    head = s if n <= max_chars else s[:max_chars]
    if any(is_unsafe(c) for c in head):
        head = "".join(_escaped(c) if is_unsafe(c) else c for c in head)
    if n > max_chars:
        head += f"... ({n} characters)"
    return head


def markup(text, max_chars: int = MAX_CHARS) -> str:
    """:func:`clean` text, escaped so that rich shows it literally inside a markup string."""
    from rich.markup import escape

    return escape(clean(text, max_chars))


def one_line(text, max_chars: int = MAX_MESSAGE_CHARS) -> str:
    """A message on one line: runs of spaces, tabs and newlines as one space, then clean.

    Other whitespace controls (``\\r``, ``\\x0b``) are shown escaped, not turned into spaces:
    they are what a file held, and a person may need to see them.
    """
    s = text if isinstance(text, str) else str(text)
    # only a bounded head is joined, whatever the length of the message
    joined = _SPACES.sub(" ", s[: 4 * max_chars]).strip(" ")
    out = clean(joined[:max_chars], max_chars)
    if len(s) > 4 * max_chars or len(joined) > max_chars:
        out += f"... ({len(s)} characters)"
    return out


_SPACES = re.compile(r"[ \t\n]+")


#: a name in a figure's title or tick labels
MAX_FIGURE_CHARS = 80


def figure_text(text, max_chars: int = MAX_FIGURE_CHARS) -> str:
    """:func:`clean` text for a matplotlib title or label: a ``$`` is shown, never mathtext
    (an odd ``$\\frac`` in a label would fail the figure)."""
    return clean(text, max_chars).replace("$", r"\$")


def markup_message(text) -> str:
    """:func:`markup` for a whole message (an error, a diff line, a question naming a file)."""
    return markup(text, MAX_MESSAGE_CHARS)
