"""Invalid command-line values, reported with the flag's name and its allowed values on the last line of output.

draccus wraps a ValueError or TypeError raised in a config's `__post_init__` into "Couldn't instantiate class X
using the given arguments" (draccus/parsers/decoding.py, `decode_dataclass`), and LeRobot prints only that. Its own
`DecodingError` goes through unwrapped, and LeRobot's `parser.wrap` (lerobot-train, lerobot-eval and this
package's console scripts) prints a DecodingError as `error: <message>` and exits 1, without a traceback. So an
invalid value is an `InvalidFlag`, a DecodingError. In lerobot-train it reaches the user inside draccus's
`policy` union message, whose last line is ours.
"""

from collections.abc import Iterable

from draccus.utils import DecodingError


class InvalidFlag(DecodingError):
    """`--flag=value` is outside `allowed` (a phrase such as "an integer >= 1", or the choices)."""

    def __init__(self, flag: str, value: object, allowed: str):
        self.flag = flag
        # An empty key path: the message carries the full flag name, and draccus's union decoding (LeRobot's
        # `policy` field) would reject a path that does not start with its own prefix.
        super().__init__((), f"--{flag}={value} is not allowed; allowed: {allowed}.")


def one_of(choices: Iterable[str]) -> str:
    return "one of " + ", ".join(choices)


def check(flag: str, value: object, ok: bool, allowed: str) -> None:
    """Raises InvalidFlag(flag, value, allowed) unless `ok`."""
    if not ok:
        raise InvalidFlag(flag, value, allowed)


def check_choice(flag: str, value: str, choices: Iterable[str]) -> None:
    choices = tuple(choices)
    check(flag, value, value in choices, one_of(choices))
