import os
import socket

import pytest


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def child_env(tmp_path_factory) -> dict:
    env = dict(os.environ)
    # A headless `wavedrive demo` saves its .rrd by default: not into the checkout.
    env["WAVEDRIVE_RECORDINGS"] = str(tmp_path_factory.mktemp("recordings"))
    env["SDL_VIDEODRIVER"] = "dummy"
    env["SDL_AUDIODRIVER"] = "dummy"
    env["PYGAME_HIDE_SUPPORT_PROMPT"] = "1"
    env.pop("NOTIFY_SOCKET", None)
    return env


