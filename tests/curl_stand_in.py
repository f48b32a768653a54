"""A stand-in for the few ``curl`` options the README's tour uses, for machines without curl.

Run as ``python curl_stand_in.py ARGS...``: ``-s``/``-S``, ``--fail-with-body`` (exit 22 on an
HTTP error, the body still printed), ``-w '\\n'``, ``-H``, ``-X``, ``-F name=value`` and
``-F name=@file``, ``--data-binary @file``, ``-d``, ``--retry N``, ``--retry-connrefused``,
``--retry-delay S`` and one URL. Anything else is refused, so the tour cannot use an option
this does not honour. It prints the body as curl does and exits as curl would.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import httpx

RETRIED = {408, 429, 500, 502, 503, 504}  # curl's transient HTTP answers


def main(argv: list[str]) -> int:
    method, url, headers = None, None, {}
    fields: dict[str, str] = {}
    files: dict[str, tuple[str, bytes]] = {}
    body: bytes | None = None
    fail, write_out, retries, delay, connrefused = False, "", 0, 1.0, False
    args = iter(argv)
    for a in args:
        if a in ("-s", "-S", "-sS", "--silent", "--show-error"):
            continue
        if a == "--fail-with-body":
            fail = True
        elif a == "-w":
            write_out = next(args).replace("\\n", "\n")
        elif a == "-H":
            key, _, value = next(args).partition(":")
            headers[key.strip()] = value.strip()
        elif a == "-X":
            method = next(args)
        elif a == "-F":
            key, _, value = next(args).partition("=")
            if value.startswith("@"):
                path = Path(value[1:])
                files[key] = (path.name, path.read_bytes())
            else:
                fields[key] = value
        elif a in ("--data-binary", "-d"):
            value = next(args)
            body = Path(value[1:]).read_bytes() if value.startswith("@") else value.encode()
            headers.setdefault("Content-Type", "application/x-www-form-urlencoded")
        elif a == "--retry":
            retries = int(next(args))
        elif a == "--retry-delay":
            delay = float(next(args))
        elif a == "--retry-connrefused":
            connrefused = True
        elif a.startswith("-") or url is not None:
            print(f"curl stand-in: option {a!r} is not supported", file=sys.stderr)
            return 2
        else:
            url = a
    if url is None:
        print("curl stand-in: no URL", file=sys.stderr)
        return 2
    method = method or ("POST" if files or fields or body is not None else "GET")
    for attempt in range(retries + 1):
        try:
            r = httpx.request(
                method, url, headers=headers, data=fields or None,
                files=files or None, content=body, timeout=120,
            )  # fmt: skip
        except httpx.ConnectError:
            if connrefused and attempt < retries:
                time.sleep(delay)
                continue
            print(f"curl stand-in: cannot connect to {url}", file=sys.stderr)
            return 7
        if r.status_code in RETRIED and attempt < retries:
            time.sleep(delay)
            continue
        break
    sys.stdout.buffer.write(r.content + write_out.encode())
    sys.stdout.flush()
    return 22 if fail and r.status_code >= 400 else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
