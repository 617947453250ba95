//! Fuzz tests (proptest) of everything the network feeds the parsers: training-set JSON and
//! CSV, WebSocket messages, streamed samples, model files. The property is that nothing
//! panics: every input gets a value or an error. `cargo test --test fuzz` runs them in CI;
//! `PROPTEST_CASES=100000 cargo test --release --test fuzz` runs them longer. Failing inputs
//! are kept by proptest in `tests/fuzz.proptest-regressions` and replayed first.

use std::sync::{Arc, OnceLock};

use handover::dataset::synth::{SynthOptions, generate};
use handover::dataset::{Format, Limits, SampleDoc, read_training_set, write_csv};
use handover::model::Model;
use handover::model::ReadyModel;
use handover::session::Session;
use handover::session::protocol;
use proptest::prelude::*;

fn valid_json() -> &'static Vec<u8> {
    static DOC: OnceLock<Vec<u8>> = OnceLock::new();
    DOC.get_or_init(|| {
        let doc = generate(&SynthOptions {
            seed: 1,
            conditions: 2,
            trajectories: 2,
            rate_hz: 30.0,
        });
        let mut doc = doc;
        for c in &mut doc.conditions {
            for t in &mut c.trajectories {
                t.samples.truncate(8);
            }
        }
        serde_json::to_vec(&doc).expect("encode")
    })
}

fn valid_csv() -> &'static Vec<u8> {
    static CSV: OnceLock<Vec<u8>> = OnceLock::new();
    CSV.get_or_init(|| {
        let doc: handover::dataset::TrainingSetDoc =
            serde_json::from_slice(valid_json()).expect("doc");
        let mut out = Vec::new();
        write_csv(&doc, &mut out).expect("csv");
        out
    })
}

fn demo() -> Arc<ReadyModel> {
    static DEMO: OnceLock<Arc<ReadyModel>> = OnceLock::new();
    DEMO.get_or_init(|| {
        let bytes = std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/models/demo.model.json"
        ))
        .expect("demo model");
        Arc::new(ReadyModel::new(
            Model::from_json(&bytes).expect("demo parses"),
        ))
    })
    .clone()
}

/// A mutation of `base`: some bytes replaced, a slice cut out, or a prefix.
fn mutated(base: &'static [u8]) -> impl Strategy<Value = Vec<u8>> {
    let n = base.len();
    prop_oneof![
        prop::collection::vec((0..n, any::<u8>()), 1..8).prop_map(move |edits| {
            let mut b = base.to_vec();
            for (i, v) in edits {
                b[i] = v;
            }
            b
        }),
        (0..n, 0..n).prop_map(move |(a, b)| {
            let (a, b) = (a.min(b), a.max(b));
            [&base[..a], &base[b..]].concat()
        }),
        (0..n).prop_map(move |k| base[..k].to_vec()),
    ]
}

fn small_limits() -> Limits {
    Limits {
        max_samples_per_trajectory: 1_000,
        ..Limits::default()
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_panic_the_training_set_readers(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        let _ = read_training_set(&bytes, Format::Json, &small_limits());
        let _ = read_training_set(&bytes, Format::Csv, &small_limits());
    }

    #[test]
    fn mutated_json_training_sets_never_panic(bytes in mutated(valid_json())) {
        let _ = read_training_set(&bytes, Format::Json, &small_limits());
    }

    #[test]
    fn mutated_csv_training_sets_never_panic(bytes in mutated(valid_csv())) {
        let _ = read_training_set(&bytes, Format::Csv, &small_limits());
    }

    #[test]
    fn arbitrary_websocket_messages_never_panic(text in ".{0,200}") {
        let _ = protocol::parse(&text);
    }

    #[test]
    fn json_shaped_websocket_messages_never_panic(
        kind in prop::option::of(prop_oneof![Just("sample".to_string()), Just("batch".to_string()), Just("reset".to_string()), Just("settings".to_string()), ".{0,8}"]),
        t in prop::option::of(any::<f64>()),
        position in prop::option::of(prop::array::uniform3(any::<f64>())),
        samples in prop::option::of(0usize..3),
        decision in prop::option::of(-5.0f64..5.0),
    ) {
        let mut m = serde_json::Map::new();
        if let Some(k) = kind { m.insert("type".into(), k.into()); }
        if let Some(t) = t { m.insert("t".into(), serde_json::json!(t)); }
        if let Some(p) = position { m.insert("position".into(), serde_json::json!(p)); }
        if let Some(n) = samples {
            m.insert("samples".into(), serde_json::json!(vec![serde_json::json!({"t": 0.0, "position": [0, 0, 1], "orientation": [1, 0, 0, 0]}); n]));
        }
        if let Some(d) = decision { m.insert("decision".into(), serde_json::json!({"theta_nom": d})); }
        let _ = protocol::parse(&serde_json::Value::Object(m).to_string());
    }

    #[test]
    fn arbitrary_samples_never_panic_a_session(
        samples in prop::collection::vec(
            (any::<f64>(), prop::array::uniform3(-2.0f64..2.0), prop::array::uniform4(-1.5f64..1.5)),
            1..40,
        ),
        t_steps in prop::collection::vec(-0.01f64..0.05, 40),
    ) {
        let mut session = Session::new(demo(), demo().model.options.decision);
        let mut t = 0.0;
        for (k, (wild_t, position, orientation)) in samples.into_iter().enumerate() {
            t += t_steps[k];
            let t = if k % 7 == 3 { wild_t } else { t };
            let _ = session.push(&SampleDoc { t, position, orientation });
            let _ = session.state();
            let _ = session.prediction();
        }
    }

    #[test]
    fn truncated_model_files_are_errors(cut in 0usize..2_000) {
        static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
        let bytes = BYTES.get_or_init(|| {
            std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/models/demo.model.json")).expect("demo")
        });
        prop_assert!(Model::from_json(&bytes[..cut.min(bytes.len())]).is_err());
    }
}
