#!/usr/bin/env python3
"""A client of `colmin serve` with nothing but Python's standard library (3.7 or later).

As a module:

    from colmin_client import Client
    client = Client("http://127.0.0.1:8080")
    answer = client.negotiate(request)        # a dict as in docs/serve.md
    for m in answer["members"]:
        print(m["name"], m["intent"])

From the command line:

    python3 colmin_client.py --url http://127.0.0.1:8080 crossing.json
    python3 colmin_client.py --url http://127.0.0.1:8080 --health

A refused request raises ColminError with the HTTP status and the field at fault; a full
queue (503) is retried after the server's Retry-After, a few times.
"""

import argparse
import json
import sys
import time
import urllib.error
import urllib.request

__all__ = ["Client", "ColminError"]


class ColminError(Exception):
    """The service refused a request: `status` is the HTTP status, `field` the request field
    at fault (None when the refusal is not about one field), `message` why."""

    def __init__(self, status, message, field=None):
        self.status = status
        self.message = message
        self.field = field
        if field:
            text = "HTTP {}: {}: {}".format(status, field, message)
        else:
            text = "HTTP {}: {}".format(status, message)
        Exception.__init__(self, text)


class Client(object):
    """The service at `url` (for example http://127.0.0.1:8080)."""

    def __init__(self, url="http://127.0.0.1:8080", timeout=30.0, retries=3):
        self.url = url.rstrip("/")
        self.timeout = timeout
        self.retries = retries

    def negotiate(self, request):
        """Negotiates a group: `request` is a dict (or a JSON string); returns the answer as
        a dict."""
        body = request if isinstance(request, str) else json.dumps(request)
        return self._call("POST", "/v1/negotiate", body.encode("utf-8"))

    def health(self):
        """The service's /health as a dict."""
        return self._call("GET", "/health", None)

    def openapi(self):
        """The service's OpenAPI document as a dict."""
        return self._call("GET", "/openapi.json", None)

    def _call(self, method, path, body):
        attempt = 0
        while True:
            req = urllib.request.Request(self.url + path, data=body, method=method)
            if body is not None:
                req.add_header("Content-Type", "application/json")
            try:
                with urllib.request.urlopen(req, timeout=self.timeout) as resp:
                    return json.loads(resp.read().decode("utf-8"))
            except urllib.error.HTTPError as e:
                status, text = e.code, e.read().decode("utf-8", "replace")
                retry_after = e.headers.get("Retry-After")
                e.close()
            if status == 503 and attempt < self.retries:
                attempt += 1
                try:
                    wait = float(retry_after) if retry_after else 1.0
                except ValueError:
                    wait = 1.0
                time.sleep(min(max(wait, 0.0), 30.0))
                continue
            raise _error(status, text)


def _error(status, text):
    try:
        err = json.loads(text).get("error", {})
        return ColminError(status, err.get("message", text), err.get("field"))
    except (ValueError, AttributeError):
        return ColminError(status, text)


def main(argv=None):
    p = argparse.ArgumentParser(description="Ask `colmin serve` to negotiate a conflict group.")
    p.add_argument("request", nargs="?", help="a request file (JSON); - for standard input")
    p.add_argument("--url", default="http://127.0.0.1:8080", help="the service (default %(default)s)")
    p.add_argument("--health", action="store_true", help="print the service's /health")
    p.add_argument("--timeout", type=float, default=30.0, help="seconds per request (default %(default)s)")
    args = p.parse_args(argv)
    client = Client(args.url, timeout=args.timeout)
    try:
        if args.health:
            out = client.health()
        elif args.request:
            if args.request == "-":
                text = sys.stdin.read()
            else:
                with open(args.request, "r") as f:
                    text = f.read()
            out = client.negotiate(text)
        else:
            p.error("give a request file, or --health")
            return 2
    except ColminError as e:
        sys.stderr.write("colmin: {}\n".format(e))
        return 1
    except (urllib.error.URLError, OSError) as e:
        sys.stderr.write("colmin: cannot reach {}: {}\n".format(args.url, e))
        return 1
    json.dump(out, sys.stdout, sort_keys=True)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
