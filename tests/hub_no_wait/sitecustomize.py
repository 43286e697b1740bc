"""Put before tests/fake_hub on a subprocess's PYTHONPATH (Python runs the first sitecustomize it finds): the retries of
`huggingface_hub`'s HTTP backoff (`huggingface_hub.utils._http`) happen without their waits (1 + 2 + 4 + 8 + 8 s
against a fake Hub that fails every attempt at once, tests/test_bad_inputs.py), then tests/fake_hub/sitecustomize.py
runs as it would on its own."""

import importlib.util
import time
import types
from pathlib import Path

from huggingface_hub.utils import _http

_http.time = types.SimpleNamespace(**{name: getattr(time, name) for name in dir(time) if not name.startswith("_")})
_http.time.sleep = lambda seconds: None

_spec = importlib.util.spec_from_file_location("_fake_hub_sitecustomize",
                                               Path(__file__).parents[1] / "fake_hub" / "sitecustomize.py")  # fmt: skip
_spec.loader.exec_module(importlib.util.module_from_spec(_spec))
