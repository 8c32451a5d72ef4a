"""Ask a running `safetrack serve` for plans over Zenoh.

safetrack serve &                     # listens on tcp/127.0.0.1:7447, key safetrack/plan
python examples/plan_client.py examples/plan-n10m10.json
"""

import json
import sys

import zenoh

from safetrack.service import DEFAULT_KEY, DEFAULT_LISTEN, request
from safetrack.team.zenoh_transport import session_config


def main(path: str) -> None:
    problem = json.loads(open(path).read())
    session = zenoh.open(session_config(connect=[DEFAULT_LISTEN]))
    try:
        ok, reply, wall_ms = request(session, problem, key=DEFAULT_KEY)
    finally:
        session.close()
    if not ok:
        sys.exit(f"error: {reply['error']}")
    print(json.dumps(reply["controls"]), f"f = {reply['objective']:.4f}", f"({wall_ms:.2f} ms)")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "examples/plan-n10m10.json")
