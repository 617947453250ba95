"""Stream a recorded trajectory to handover and print what comes back.

    pip install ./clients/python
    python3 examples/stream.py --model demo --condition 1 examples/train.json

Sends each sample of one trajectory at its recorded pace over a streaming session
(`Client.stream`, the WebSocket `GET /v1/models/{id}/stream`) from a second thread, and
prints eliminations, the nomination and predictions with the time since the sample that
caused them was sent.
"""

import argparse
import json
import threading
import time

from handover_client import Client, Eliminated, Error, Nominated, Prediction, Probabilities, Session


def main(args: argparse.Namespace) -> None:
    with open(args.file) as f:
        condition = json.load(f)["conditions"][args.condition]
    samples = condition["trajectories"][args.trajectory]["samples"]
    sent: dict[int, float] = {}

    with Client(args.url, token=args.token) as client, client.stream(args.model) as session:

        def send() -> None:
            start, t0 = time.monotonic(), samples[0]["t"]
            for step, s in enumerate(samples, 1):
                time.sleep(max(0.0, start + s["t"] - t0 - time.monotonic()))
                sent[step] = time.monotonic()
                session.send(s["t"], s["position"], s["orientation"])

        sender = threading.Thread(target=send, daemon=True)
        sender.start()
        for m in session:
            step = getattr(m, "step", None) or getattr(m, "from_step", None)
            ms = 1e3 * (time.monotonic() - sent[step]) if step in sent else float("nan")
            if isinstance(m, Session):
                print(f"session {m.session_id} on {m.model}: conditions {', '.join(m.conditions)}")
            elif isinstance(m, (Eliminated, Nominated)):
                kind = "nominated" if isinstance(m, Nominated) else "eliminated"
                print(f"step {m.step}: {kind} {m.condition} ({m.rule}) {ms:.2f} ms")
            elif isinstance(m, Prediction):
                print(
                    f"step {m.from_step}: prediction {m.horizon_s:.2f} s ahead, "
                    f"final position {[round(x, 3) for x in m.final_pose.position]} {ms:.2f} ms"
                )
            elif isinstance(m, Error):
                print(f"error: {m.code}: {m.message}")
            elif isinstance(m, Probabilities) and m.step == len(samples):
                break
        sender.join()
        latest = session.latest
    print(f"nominated {latest.nominated} after {latest.step} samples; true condition: {condition['label']}")


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("file", help="training-set JSON holding the trajectory")
    p.add_argument("--url", default="http://127.0.0.1:8080")
    p.add_argument("--token", help="bearer token, if the service needs one")
    p.add_argument("--model", default="demo")
    p.add_argument("--condition", type=int, default=0, help="condition index")
    p.add_argument("--trajectory", type=int, default=0, help="trajectory index")
    main(p.parse_args())
