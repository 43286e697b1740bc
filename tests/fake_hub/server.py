"""A Hugging Face Hub stand-in at the HTTP boundary, for tests: the real `huggingface_hub` client talks to it.

The Hub is unreachable here, and no library fakes its HTTP API, so this implements by hand the few endpoints
that `LeRobotDataset.push_to_hub`, LeRobot's model push, `snapshot_download`, `hf_hub_download` and
`LeRobotDataset(repo_id)` call: repo creation, preupload/commit (every file is a "regular", base64-inlined
file, so no LFS or Xet storage is needed), refs and tags, repo info, the recursive tree listing, file
resolution (HEAD and GET) and the card's YAML validation. Every commit is an immutable snapshot, so a tag
points at the files as they were when it was made. Anything else answers 404 with the unhandled route, so
a client change shows up as a clear test failure. `hub.fail(action, how)` makes the requests of an API action
(e.g. "commit") fail, as an upload interrupted by a Hub that is down: answered 500, or their connection dropped
unanswered (huggingface_hub retries both, so a failure that should reach the caller must outlast its retries).

Clients reach it through `huggingface_hub`'s own configuration: `HF_ENDPOINT=<hub.url>`, plus an HTTP client
(`huggingface_hub.set_client_factory`) that sends the one hard-coded `https://huggingface.co` call (the card's
YAML validation) there too. `hub.patch_client(monkeypatch)` does both in this process; subprocesses get them
from `hub.env()` (tests/fake_hub/sitecustomize.py installs the client).
"""

import base64
import hashlib
import json
import re
import threading
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qs, unquote, urlparse

_API = re.compile(r"^/api/(models|datasets|spaces)/([^/]+/[^/]+)/(preupload|commit|refs|tag|revision|tree)(?:/(.*))?$")
_RESOLVE = re.compile(r"^/(?:(datasets|spaces)/)?([^/]+/[^/]+)/resolve/([^/]+)/(.+)$")


def git_blob_sha(content: bytes) -> str:
    """The git object id of a file, which the Hub reports as a regular file's `oid` and ETag."""
    return hashlib.sha1(b"blob %d\0" % len(content) + content).hexdigest()


@dataclass
class Repo:
    commits: dict[str, dict[str, bytes]] = field(default_factory=lambda: {"0" * 40: {}})
    branches: dict[str, str] = field(default_factory=lambda: {"main": "0" * 40})
    tags: dict[str, str] = field(default_factory=dict)

    def resolve(self, revision: str) -> str | None:
        """Commit sha of a branch, tag or sha; None when unknown."""
        revision = unquote(revision)
        if revision in self.commits:
            return revision
        return self.branches.get(revision) or self.tags.get(revision)


class FakeHub:
    """In-memory Hub on 127.0.0.1 (a free port); `start()` / `stop()` or use as a context manager."""

    def __init__(self):
        self.repos: dict[tuple[str, str], Repo] = {}
        self.requests: list[str] = []
        self.failures: list[list] = []  # [API action, "500" | "drop", requests left to fail or None: all]
        self._lock = threading.Lock()
        hub = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # keep test output clean
                pass

            def do_GET(self):
                hub._handle(self, "GET")

            def do_HEAD(self):
                hub._handle(self, "HEAD")

            def do_POST(self):
                hub._handle(self, "POST")

            def do_DELETE(self):
                hub._handle(self, "DELETE")

        self._server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self._server.server_address[1]}"
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    def start(self) -> "FakeHub":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._server.shutdown()
        self._server.server_close()

    def __enter__(self) -> "FakeHub":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def env(self) -> dict[str, str]:
        """Environment of a subprocess that talks to this hub (prepend FAKE_HUB_DIR to its PYTHONPATH)."""
        return {"HF_ENDPOINT": self.url, "FAKE_HUB_URL": self.url, "HF_HUB_OFFLINE": "0", "HF_TOKEN": "hf_fake"}

    def patch_client(self, monkeypatch) -> None:
        """Points this process's `huggingface_hub` at the fake (it reads HF_ENDPOINT once, at import)."""
        from huggingface_hub import constants, hf_api

        for name, value in self.env().items():
            monkeypatch.setenv(name, value)
        monkeypatch.setattr(constants, "ENDPOINT", self.url)
        monkeypatch.setattr(
            constants, "HUGGINGFACE_CO_URL_TEMPLATE", self.url + "/{repo_id}/resolve/{revision}/{filename}"
        )
        monkeypatch.setattr(constants, "HF_HUB_OFFLINE", False)
        monkeypatch.setattr(hf_api.api, "endpoint", self.url)  # the instance behind `upload_file` & co.
        install_client(self.url)

    # ------------------------------------------------------------------------------------------ queries
    def files(self, repo_id: str, repo_type: str = "model", revision: str = "main") -> dict[str, bytes]:
        """path -> content of a repo at a branch, tag or commit."""
        repo = self.repos[(repo_type, repo_id)]
        return repo.commits[repo.resolve(revision)]

    def tags(self, repo_id: str, repo_type: str = "model") -> list[str]:
        return sorted(self.repos[(repo_type, repo_id)].tags)

    def fail(self, action: str, how: str = "500", times: int | None = None) -> None:
        """The next `times` requests (None: every one until `failures` is cleared) of API `action` (preupload,
        commit, ...) of any repo fail: answered 500 ("500") or their connection closed with no answer ("drop");
        nothing of them is applied."""
        if how not in ("500", "drop"):
            raise ValueError(f"how must be '500' or 'drop', got {how!r}")
        with self._lock:
            self.failures.append([action, how, times])

    # ----------------------------------------------------------------------------------------- handling
    def _failure(self, path: str) -> str | None:
        """How the request of `path` fails (counting it against its failure), or None."""
        match = _API.match(path)
        with self._lock:
            for failure in self.failures:
                action, how, left = failure
                if match and match.group(3) == action:
                    if left is not None:
                        failure[2] = left - 1
                        if failure[2] == 0:
                            self.failures.remove(failure)
                    return how
        return None

    def _handle(self, req: BaseHTTPRequestHandler, method: str) -> None:
        url = urlparse(req.path)
        body = req.rfile.read(int(req.headers.get("Content-Length") or 0)) if method in ("POST", "DELETE") else b""
        self.requests.append(f"{method} {url.path}")
        if (how := self._failure(url.path)) == "drop":
            req.close_connection = True  # no status line, no body: the client sees the connection end
            return
        if how == "500":
            data = json.dumps({"error": "fake hub: internal error (injected)"}).encode()
            req.send_response(500)
            req.send_header("Content-Type", "application/json")
            req.send_header("Content-Length", str(len(data)))
            req.end_headers()
            req.wfile.write(data)
            return
        try:
            with self._lock:
                status, payload, headers = self._route(method, url.path, parse_qs(url.query), body)
        except KeyError as err:
            status, payload, headers = 404, {"error": f"not found: {err}"}, {"X-Error-Code": "RepoNotFound"}
        data = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
        req.send_response(status)
        for name, value in headers.items():
            req.send_header(name, value)
        if not isinstance(payload, bytes):
            req.send_header("Content-Type", "application/json")
        req.send_header("Content-Length", str(len(data)))
        req.end_headers()
        if method != "HEAD":
            req.wfile.write(data)

    def _route(self, method: str, path: str, query: dict, body: bytes):
        if method == "POST" and path == "/api/repos/create":
            spec = json.loads(body)
            repo_type = spec.get("type") or "model"
            repo_id = f"{spec['organization']}/{spec['name']}" if spec.get("organization") else spec["name"]
            self.repos.setdefault((repo_type, repo_id), Repo())
            prefix = "" if repo_type == "model" else f"{repo_type}s/"
            return 200, {"url": f"{self.url}/{prefix}{repo_id}", "name": repo_id}, {}
        if method == "POST" and path == "/api/validate-yaml":
            return 200, {}, {}
        if match := _API.match(path):
            kind, repo_id, action, rest = match.groups()
            return self._api(method, kind[:-1], repo_id, action, rest or "", query, body)
        if (match := _RESOLVE.match(path)) and method in ("GET", "HEAD"):
            kind, repo_id, revision, filename = match.groups()
            return self._resolve(kind[:-1] if kind else "model", repo_id, revision, unquote(filename))
        return 404, {"error": f"fake hub: unhandled {method} {path}"}, {}

    def _api(self, method, repo_type, repo_id, action, rest, query, body):
        repo = self.repos[(repo_type, repo_id)]
        if action == "preupload":
            files = json.loads(body)["files"]
            return 200, {"files": [{"path": f["path"], "uploadMode": "regular", "shouldIgnore": False}
                                   for f in files]}, {}  # fmt: skip
        if action == "commit":
            return self._commit(repo, repo_type, repo_id, unquote(rest) or "main", body)
        if action == "refs":
            refs = {
                "branches": [
                    {"name": n, "ref": f"refs/heads/{n}", "targetCommit": s} for n, s in repo.branches.items()
                ],
                "tags": [{"name": n, "ref": f"refs/tags/{n}", "targetCommit": s} for n, s in repo.tags.items()],
                "converts": [],
            }
            return 200, refs, {}
        if action == "tag" and method == "POST":
            sha = repo.resolve(rest or "main")
            if sha is None:
                return 404, {"error": f"revision {rest}"}, {"X-Error-Code": "RevisionNotFound"}
            repo.tags[json.loads(body)["tag"]] = sha
            return 200, {}, {}
        if action == "tag" and method == "DELETE":
            if repo.tags.pop(unquote(rest), None) is None:
                return 404, {"error": f"tag {rest}"}, {"X-Error-Code": "RevisionNotFound"}
            return 200, {}, {}
        revision, _, sub = (rest or "main").partition("/")
        sha = repo.resolve(revision)
        if sha is None:
            return 404, {"error": f"revision {revision}"}, {"X-Error-Code": "RevisionNotFound"}
        files = repo.commits[sha]
        if action == "revision":
            siblings = [{"rfilename": p, "size": len(c)} for p, c in sorted(files.items())]
            return 200, {"id": repo_id, "sha": sha, "siblings": siblings, "private": False, "tags": []}, {}
        if action == "tree":
            prefix = f"{sub.rstrip('/')}/" if sub else ""
            entries = [{"type": "file", "oid": git_blob_sha(c), "size": len(c), "path": p}
                       for p, c in sorted(files.items()) if p.startswith(prefix)]  # fmt: skip
            return 200, entries, {}
        return 404, {"error": f"fake hub: unhandled {method} {action}"}, {}

    def _commit(self, repo: Repo, repo_type: str, repo_id: str, branch: str, body: bytes):
        files = dict(repo.commits[repo.branches[branch]])
        for line in body.decode().splitlines():
            item = json.loads(line)
            value = item["value"]
            if item["key"] == "file":
                files[value["path"]] = base64.b64decode(value["content"])
            elif item["key"] == "deletedFile":
                files.pop(value["path"], None)
            elif item["key"] == "deletedFolder":
                files = {p: c for p, c in files.items() if not p.startswith(value["path"].rstrip("/") + "/")}
            elif item["key"] != "header":
                return 400, {"error": f"fake hub: unsupported commit operation {item['key']}"}, {}
        sha = hashlib.sha1(f"{repo_id}:{len(repo.commits)}".encode()).hexdigest()
        repo.commits[sha] = files
        repo.branches[branch] = sha
        prefix = "" if repo_type == "model" else f"{repo_type}s/"
        return 200, {"commitUrl": f"{self.url}/{prefix}{repo_id}/commit/{sha}", "commitOid": sha}, {}

    def _resolve(self, repo_type: str, repo_id: str, revision: str, filename: str):
        repo = self.repos[(repo_type, repo_id)]
        sha = repo.resolve(revision)
        if sha is None:
            return 404, {"error": f"revision {revision}"}, {"X-Error-Code": "RevisionNotFound"}
        content = repo.commits[sha].get(filename)
        if content is None:
            return 404, {"error": f"entry {filename}"}, {"X-Error-Code": "EntryNotFound"}
        return 200, content, {"X-Repo-Commit": sha, "ETag": f'"{git_blob_sha(content)}"',
                              "Content-Type": "application/octet-stream"}  # fmt: skip


def install_client(url: str | None) -> None:
    """Makes `huggingface_hub`'s shared HTTP client send requests for https://huggingface.co to `url`.

    `None` restores the default client.
    """
    import httpx
    from huggingface_hub import set_client_factory
    from huggingface_hub.utils._http import default_client_factory, hf_request_event_hook

    if url is None:
        set_client_factory(default_client_factory)
        return

    target = httpx.URL(url)

    class ToFakeHub(httpx.HTTPTransport):
        def handle_request(self, request: httpx.Request) -> httpx.Response:
            if request.url.host == "huggingface.co":
                request.url = request.url.copy_with(scheme=target.scheme, host=target.host, port=target.port)
            return super().handle_request(request)

    def factory() -> httpx.Client:  # default_client_factory's client with another transport
        return httpx.Client(
            event_hooks={"request": [hf_request_event_hook]}, follow_redirects=True, timeout=None, transport=ToFakeHub()
        )

    set_client_factory(factory)
