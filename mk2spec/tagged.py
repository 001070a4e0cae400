"""Numbered lines, version 2 of the MK2's command lines: each host line carries the host's number for it, and
each reply line that number and a checksum of its own (docs/mk2-protocol.md, "Numbered lines").

    host -> controller   #ss BODY*HH CR          ss: the line's number, 2 hex digits (mod 256)
    controller -> host   #ss REPLY*HH CR LF      every reply line of line ss, then its prompt,
                         #ss >n*HH CR LF         n: how many reply lines came before it;
                         #ss .*HH CR LF          or, for a reply that is `Done.` alone, this line
                                                 (its answer and its prompt: 10 bytes, as on unnumbered lines)

The checksum is the XOR of the bytes before '*' (as everywhere in mk2spec.protocol), the tag
included. A controller that speaks it says so in its VER reply (`... lines 1 2`); the host turns
it on with `LINES 2` (answered `Done.`, untagged). From then on:

- the controller refuses an untagged command line (`*** SEQUENCE REQUIRED`, untagged; the poll `Q`
  stays untagged: its answer is a checksummed frame that names itself);
- a reply is paired by its number, never by its order: the host discards (and counts) one whose
  number is not among the lines it awaits, and takes an answer only whole (its prompt's count of
  lines came, every one with a good checksum);
- a line the controller has answered, sent again with the same number and body within the last
  REPLAY_WINDOW numbers, is answered with the reply it gave and not executed again, so the host
  may send a line again after a timeout without applying it twice;
- a line refused for its checksum was not executed and is not remembered: sent again, it runs.

`LINES 2` again (a reconnect) forgets the remembered replies; the host starts its numbers at 0.
Everything here is pure: bytes in, values out; a malformed reply comes back as `Garbled`.
"""

from __future__ import annotations

from dataclasses import dataclass

from mk2spec.protocol import Done, ErrorLine, Garbled, LineKind, Prompt, Text, checksum

LINES = 2  # the version of the command lines this module speaks
REPLAY_WINDOW = 64  # numbers a controller remembers its replies for (the host has 4 lines in flight)
TAG_BYTES = 4 + 3  # "#ss " and "*HH": what the numbering adds to every line, each way


@dataclass(frozen=True)
class Tagged:
    """A reply line of line `seq` (numbered lines): what it says, as mk2spec.protocol reads it; a
    prompt has the count of the reply lines before it."""

    seq: int
    msg: Prompt | Done | ErrorLine | Text
    count: int | None = None
    done: bool = False  # the prompt of an answer that is `Done.` alone (`#ss .`)


def tag_line(seq: int, text: str) -> bytes:
    """A numbered host line: `#ss text*HH` and CR."""
    raw = f"#{seq & 0xFF:02X} {text}".encode("ascii")
    return raw + b"*" + checksum(raw).encode() + b"\r"


def tag_reply(seq: int, text: str) -> bytes:
    """A controller's numbered reply line: `#ss text*HH` and CR LF (a prompt's text: '>n')."""
    raw = f"#{seq & 0xFF:02X} {text}".encode("ascii")
    return raw + b"*" + checksum(raw).encode() + b"\r\n"


def tag_answer(seq: int, lines: tuple[str, ...]) -> list[bytes]:
    """A whole numbered answer: its lines and the prompt counting them; `Done.` alone as one
    line (`#ss .`)."""
    if lines == ("Done.",):
        return [tag_reply(seq, ".")]
    return [tag_reply(seq, line) for line in lines] + [tag_reply(seq, f">{len(lines)}")]


def _reply_text(text: str) -> Prompt | Done | ErrorLine | Text:
    if text == "Done.":
        return Done()
    if text.startswith("***"):
        return ErrorLine(text[3:].strip())
    return Text(text)


def parse_tagged_reply(line: bytes) -> Tagged | Garbled:
    """A controller line that starts with '#' (without its line end)."""
    why = _check(line)
    if why is not None:
        return Garbled(f"tagged reply: {why}", line, LineKind.COMMAND, why.startswith(("bad", "no")))
    seq, text = int(line[1:3], 16), line[4:-3].decode("ascii")
    if text[:1] == ">" and text[1:].isdigit():
        return Tagged(seq, Prompt(), int(text[1:]))
    if text == ".":
        return Tagged(seq, Prompt(), 0, done=True)
    return Tagged(seq, _reply_text(text))


def split_tagged_line(line: bytes) -> tuple[int | None, bytes | None]:
    """A host line that starts with '#', as the controller reads it: (its number, its body without
    tag and checksum); the body None when the checksum fails (never executed), the number None
    too when it cannot be read (no reply can name it)."""
    why = _check(line)
    seq = int(line[1:3], 16) if len(line) >= 3 and _is_hex(line[1:3]) else None
    if why is not None:
        return seq, None
    return seq, line[4:-3]


def _is_hex(b: bytes) -> bool:
    return all(c in b"0123456789ABCDEF" for c in b)


def _check(line: bytes) -> str | None:
    """Why a tagged line is not good (None: it is): its shape, then its checksum."""
    if len(line) < 7 or line[:1] != b"#" or not _is_hex(line[1:3]) or line[3:4] != b" ":
        return "no tag"
    if line[-3:-2] != b"*" or not _is_hex(line[-2:]):
        return "no checksum"
    if checksum(line[:-3]) != line[-2:].decode():
        return f"bad checksum {line[-2:].decode()} (computed {checksum(line[:-3])})"
    return None


def line_versions_of(version_reply: str) -> tuple[int, ...]:
    """The line versions a VER reply names (`... lines 1 2`); an older controller names none: 1."""
    words = version_reply.split()
    if "lines" not in words:
        return (1,)
    out = []
    for w in words[words.index("lines") + 1 :]:
        if not w.isdigit():
            break
        out.append(int(w))
    return tuple(out) or (1,)
