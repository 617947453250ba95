"""Stream a recorded trajectory to handover and print what comes back.

    pip install websockets
    python3 examples/stream.py --model demo examples/train.json

Sends each sample of one trajectory at its recorded pace over the WebSocket session
(GET /v1/models/{id}/stream) and prints eliminations, the nomination and predictions with
the time since the sample that caused them was sent.
"""
import argparse, asyncio, json, time

import websockets


async def main(args):
    condition = json.load(open(args.file))["conditions"][args.condition]
    samples = condition["trajectories"][args.trajectory]["samples"]
    sent = {}
    async with websockets.connect(f"{args.url}/v1/models/{args.model}/stream") as ws:
        print(json.loads(await ws.recv()))  # the "session" message

        async def send():
            start, t0 = time.monotonic(), samples[0]["t"]
            for step, s in enumerate(samples, 1):
                await asyncio.sleep(max(0.0, start + s["t"] - t0 - time.monotonic()))
                sent[step] = time.monotonic()
                await ws.send(json.dumps(s))

        sender = asyncio.create_task(send())
        async for text in ws:
            m = json.loads(text)
            step = m.get("step") or m.get("from_step")
            ms = 1e3 * (time.monotonic() - sent[step]) if step in sent else float("nan")
            if m["type"] in ("eliminated", "nominated"):
                print(f"step {step}: {m['type']} {m['condition']} ({m['rule']}) {ms:.2f} ms")
            elif m["type"] == "prediction":
                print(f"step {step}: prediction {m['horizon_s']:.2f} s ahead, "
                      f"final position {m['final_pose']['position']} {ms:.2f} ms")
            elif m["type"] == "error":
                print("error:", m)
            if m["type"] == "probabilities" and step == len(samples):
                break
        await sender
    print(f"true condition: {condition['label']}")


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("file", help="training-set JSON holding the trajectory")
    p.add_argument("--url", default="ws://127.0.0.1:8080")
    p.add_argument("--model", default="demo")
    p.add_argument("--condition", type=int, default=0, help="condition index")
    p.add_argument("--trajectory", type=int, default=0, help="trajectory index")
    asyncio.run(main(p.parse_args()))
