"""Zenoh sessions on one machine, for team mode, the planning service and the bench: explicit
loopback endpoints with multicast scouting off, free ports, and the user-password
credentials that keep outside sessions out. Imports nothing of safetrack: team mode
(:mod:`safetrack.team.zenoh_transport`), :mod:`safetrack.service` and the bench share it."""

from __future__ import annotations

import json
import os
import secrets
import socket
from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Credentials:
    """A run's Zenoh user-password credentials: what a session presents (``user``,
    ``password``) and the dictionary file a listening session checks others against."""

    user: str
    password: str
    dictionary: str  # path of the file "user:password", mode 0600

    @classmethod
    def make(cls, folder: str) -> Credentials:
        user, password = "safetrack", secrets.token_urlsafe(32)
        path = os.path.join(folder, "credentials")
        descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(descriptor, "w") as file:
            file.write(f"{user}:{password}\n")
        return cls(user, password, path)


def session_config(
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    mode: str = "peer",
    gossip: bool = False,
    credentials: Credentials | None = None,
    max_message_size: int | None = None,
):
    """A session on explicit endpoints, with multicast scouting off (and gossip unless
    asked for: it only tells peers of endpoints they already could reach); with
    ``credentials`` it presents them and admits only sessions that present them too; with
    ``max_message_size`` (bytes) Zenoh drops a longer message before buffering it."""
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", json.dumps(gossip))
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if max_message_size is not None:
        config.insert_json5("transport/link/rx/max_message_size", str(max_message_size))
    if credentials is not None:
        usrpwd = {
            "user": credentials.user,
            "password": credentials.password,
            "dictionary_file": credentials.dictionary,
        }
        config.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    return config


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]
