"""Put on a subprocess's PYTHONPATH (with FAKE_HUB_URL set) so that real console scripts talk to the fake Hub.

It only configures `huggingface_hub`'s HTTP client (see tests/fake_hub/server.py); HF_ENDPOINT does the rest.
"""

import os

if os.environ.get("FAKE_HUB_URL"):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("_fake_hub_server", Path(__file__).with_name("server.py"))
    server = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(server)
    server.install_client(os.environ["FAKE_HUB_URL"])
