"""``colmin.negotiate``: one conflict group's negotiation in this process, with the request and
the answer of ``colmin serve``'s ``POST /v1/negotiate`` (docs/serve.md has the fields)."""

import json
from collections.abc import Mapping

from . import _colmin

RequestError = _colmin.RequestError


def negotiate(group, method=None, models=None, *, seed=None, params=None, budget_s=None, config=None):
    """Negotiates ``group`` and returns the answer (a dict, as the service's JSON).

    ``group`` is a request as ``POST /v1/negotiate`` takes it: a dict (or its JSON text) with
    ``members`` and optionally ``objects``, ``method``, ``models``, ``params``, ``seed``,
    ``budget_s`` and ``time``. The keyword arguments, where given, replace the request's keys
    of the same name. ``models`` chooses per role between ``"server"`` (the model that
    ``config``'s ``[models]`` configures for the role, the embedded model by default) and the
    built-in models (``"builtin:embedded"``, ``"builtin:random"``, ...), as a request to the
    service does. ``config`` is a configuration file's path or TOML text (the operator's side:
    what ``colmin serve --config`` reads); its models are built once per process.

    A request colmin cannot serve raises ``colmin.RequestError`` (a ``ValueError``) whose
    ``field`` names what is wrong, where the service answers 400.
    """
    if isinstance(group, (str, bytes, bytearray)):
        try:
            request = json.loads(group)
        except ValueError as e:
            raise _request_error("body", "not JSON: %s" % e) from None
    elif isinstance(group, Mapping):
        request = dict(group)
    else:
        raise TypeError("group: expected a dict or its JSON text, not %s" % type(group).__name__)
    if not isinstance(request, dict):
        raise _request_error("body", "must be a JSON object")
    for key, value in (
        ("method", method),
        ("models", models),
        ("seed", seed),
        ("params", params),
        ("budget_s", budget_s),
    ):
        if value is not None:
            request[key] = value
    try:
        text = json.dumps(request, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise _request_error("body", "cannot be written as JSON: %s" % e) from None
    return json.loads(_colmin.negotiate(text, config))


def _request_error(field, reason):
    e = RequestError("%s: %s" % (field, reason))
    e.field = field
    e.reason = reason
    return e
