#!/usr/bin/env bash
# The README's curl walk-through: run from the repository's top folder with the service running
# (cargo run --release -- serve). Needs curl and jq.
set -euo pipefail
# examples/train.json: 3 conditions x 5 trajectories from the seeded synthetic generator.
# A held-out test set of the same conditions, 2 trajectories each:
cargo run --release -- synth --out test.json --seed 2 --conditions 3 --trajectories 2

# 1. Upload the training set (CSV works too: see examples/train.csv and the line below).
TS=$(curl -s -X POST localhost:8080/v1/training-sets \
  -H 'content-type: application/json' --data-binary @examples/train.json | jq -r .id)
curl -s -X POST 'localhost:8080/v1/training-sets?name=small' -H 'content-type: text/csv' \
  --data-binary @examples/train.csv | jq -c '{name, trajectories}'
# => {"name":"small","trajectories":6}
curl -s localhost:8080/v1/training-sets/$TS | jq -c '{name, trajectories, samples}'
# => {"name":"synthetic-handovers-seed-1","trajectories":15,"samples":6480}

# 2. Start a fit. It answers 202 at once; poll until it is no longer queued or fitting.
M=$(curl -s -X POST localhost:8080/v1/models -H 'content-type: application/json' \
  -d "{\"training_set\": \"$TS\"}" | jq -r .id)
while curl -s localhost:8080/v1/models/$M | jq -e '.status == "queued" or .status == "fitting"' >/dev/null; do sleep 1; done
curl -s localhost:8080/v1/models/$M | jq -c '{status, kernels: [.conditions[].kernel], similarity: .calibration.similarity.kind}'
# => {"status":"ready","kernels":["product","product","product"],"similarity":"kinematic"}

# 3. Evaluate it on the held-out trajectories (SPEC 7's metrics, as `handover evaluate --json`).
curl -s -X POST localhost:8080/v1/models/$M/evaluate -H 'content-type: application/json' \
  --data-binary @test.json | jq -c '{n_test, accuracy, nominated_fraction}'
# => {"n_test":6,"accuracy":1,"nominated_fraction":1}

# 4. Predict from the first 60 % of a trajectory of condition "b-u".
jq '{samples: .conditions[1].trajectories[0].samples | .[: (length * 6 / 10 | floor)]}' test.json > partial.json
curl -s -X POST localhost:8080/v1/models/$M/predict -H 'content-type: application/json' \
  --data-binary @partial.json | jq -c '{nominated: .state.nominated, events: [.events[] | {type, condition, rule}], final_pose_source: .prediction.final_pose_source}'
# => {"nominated":"b-u","events":[{"type":"nominated","condition":"b-u","rule":"window_nomination"}],"final_pose_source":"regression"}

# 5. Stream a trajectory to a WebSocket session at its recorded pace (240 Hz); the last line:
cargo run --release -- replay --url localhost:8080 --model $M --condition b-u test.json | tail -1
# => nominated "b-u" at 41 % of the trajectory (correct; true condition "b-u")

# 6. Export the model file, import it (here into the same server, under a new id), delete.
curl -s localhost:8080/v1/models/$M/export > model.json
curl -s -X POST 'localhost:8080/v1/models/import?name=copy' -H 'content-type: application/json' \
  --data-binary @model.json | jq -c '{name, status}'
# => {"name":"copy","status":"ready"}
curl -s -X DELETE localhost:8080/v1/models/$M -o /dev/null -w '%{http_code}\n'
# => 204
