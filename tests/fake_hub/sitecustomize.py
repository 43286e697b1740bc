"""Test-only stand-in for the Hugging Face Hub, put on PYTHONPATH so real console scripts use it.

Replaces only the network calls of a push: `HfApi.create_repo`, `HfApi.upload_folder` (which copies the
folder it would upload to $FAKE_HUB_DIR/<repo_id>) and `RepoCard.validate` (an HTTP request to the hub's
YAML validator). Everything before those calls runs as in production.
"""

import os
import shutil
from pathlib import Path
from types import SimpleNamespace

if os.environ.get("FAKE_HUB_DIR"):
    from huggingface_hub import HfApi, RepoUrl
    from huggingface_hub.repocard import RepoCard

    def _create_repo(self, repo_id, *args, **kwargs):
        return RepoUrl(f"https://huggingface.co/{repo_id}")

    def _upload_folder(self, *, repo_id, folder_path, allow_patterns=None, ignore_patterns=None, **kwargs):
        destination = Path(os.environ["FAKE_HUB_DIR"]) / repo_id
        ignore = shutil.ignore_patterns(*(ignore_patterns or []))
        shutil.copytree(folder_path, destination, dirs_exist_ok=True, ignore=ignore)
        return SimpleNamespace(repo_url=RepoUrl(f"https://huggingface.co/{repo_id}"), oid="0" * 40)

    HfApi.create_repo = _create_repo
    HfApi.upload_folder = _upload_folder
    RepoCard.validate = lambda self, repo_type=None: None
