"""Strings that came from a submission, made inert where they land.

A student id (a folder name), an assignment name (free-text notebook metadata), a notebook's
file name and every message quoting the student's errors are chosen by the student. Each place
the grader writes them has its own way to be attacked, and its own function here:

- a terminal (:func:`for_terminal`): ESC/CSI/OSC sequences can move the cursor, erase the real
  score and print a fake one, or plant a hyperlink (OSC 8); C1 controls do the same on some
  terminals, carriage returns and bidi overrides make a line read as something else;
- a spreadsheet (:func:`for_csv`): a cell that starts with ``=``, ``+``, ``-`` or ``@`` is run
  as a formula by Excel, LibreOffice and Google Sheets (``=HYPERLINK(…&A2…)`` leaks the row);
- a file name (:func:`file_slug`): a 300-character name fails with ``ENAMETOOLONG`` and would
  take the whole batch's reports with it; ``/``, ``..`` and control characters do worse;
- HTML: Jinja2's autoescaping (:mod:`grader.report`) plus :func:`visible` for the controls.

>>> for_terminal("alice\\x1b[2K\\rpass 18/18")
'alice\\\\x1b[2K\\\\rpass 18/18'
>>> for_csv('=HYPERLINK("http://x/?"&A2)'), for_csv("12.5"), for_csv("-3")
('\\'=HYPERLINK("http://x/?"&A2)', '12.5', '-3')
>>> file_slug("alice-01_mj_rne")
'alice-01_mj_rne'
"""
from __future__ import annotations

import hashlib
import re

# C0 controls but \t and \n, DEL, C1; the Unicode bidi embeddings, overrides and isolates
# (a "Trojan Source" line reads in another order than it is), the zero-width and line/
# paragraph separators, the BOM (invisible characters inside a student id).
_CONTROLS = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f\u200b-\u200f\u2028-\u202e\u2060-\u2069\ufeff]")
_LINE_BREAKS = re.compile("[\t\n]")


def _escape_char(m: re.Match) -> str:
    c = m.group(0)
    return {"\r": "\\r", "\t": "\\t", "\n": "\\n"}.get(c) or (
        f"\\x{ord(c):02x}" if ord(c) < 0x100 else f"\\u{ord(c):04x}")


def visible(s: str, *, oneline: bool = False) -> str:
    """``s`` with every control, bidi and invisible character spelled out (``\\x1b``,
    ``\\u202e``); ``oneline``: also tabs and newlines, for a field that must stay one line."""
    s = _CONTROLS.sub(_escape_char, str(s))
    return _LINE_BREAKS.sub(_escape_char, s) if oneline else s


def for_terminal(s: str, *, oneline: bool = True) -> str:
    """Safe to print: no escape sequence reaches the terminal, and (``oneline``) the text
    cannot start a line of its own (a fake "pass … 18/18" under the real score)."""
    return visible(s, oneline=oneline)


def shorten(s: str, limit: int = 80) -> str:
    """At most ``limit`` characters: a name that long is shown cut, with an ellipsis."""
    s = str(s)
    return s if len(s) <= limit else s[:limit - 1] + "…"


# Excel, LibreOffice Calc and Google Sheets start a formula at these (OWASP's list), and the
# full-width forms that some locales' input normalisation turns into them.
_FORMULA_START = tuple("=+-@\t\r\n") + ("\uff1d", "\uff0b", "\uff0d", "\uff20")
_NUMBER = re.compile(r"-?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")


def for_csv(s: str) -> str:
    """A CSV cell a spreadsheet shows as text: controls spelled out, and a cell that would
    start a formula (after any leading blanks) prefixed with ``'``. A plain number stays a
    number (``-3``, ``1e+06``): it cannot be a formula."""
    s = str(s)
    if _NUMBER.fullmatch(s):
        return s
    formula = s.startswith(_FORMULA_START) or s.lstrip(" ").startswith(_FORMULA_START)
    s = visible(s, oneline=True)
    return "'" + s if formula or s.lstrip(" ").startswith(_FORMULA_START) else s


SLUG_MAX = 60   # characters of a file name's stem taken from a student id / assignment name


def file_slug(s: str, limit: int = SLUG_MAX) -> str:
    """A file-name stem from an untrusted string: ``[A-Za-z0-9_.-]`` only, no leading dot,
    at most ``limit`` characters (far below any file system's 255-byte name limit, leaving
    room for suffixes). When anything had to change, a hash of the whole string is appended,
    so two different names never share a stem and a regrade gives the same one."""
    s = str(s)
    slug = re.sub(r"[^A-Za-z0-9_.-]+", "_", s).strip("._-")
    if slug == s and 0 < len(slug) <= limit:
        return slug
    tag = hashlib.sha256(s.encode("utf-8", "surrogatepass")).hexdigest()[:8]
    return f"{slug[:limit - 9].rstrip('._-')}-{tag}" if slug else tag
