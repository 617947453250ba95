//! The README's curl walk-through, run literally (with `cargo run --release --` replaced by the
//! built binary and `localhost:8080` by a server on port 0): every `# =>` line is what the
//! command above it must print.

use crate::support::TestServer;

/// The first `sh` block after `## Use the service with curl`.
fn walkthrough() -> String {
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).expect("README");
    let section = readme
        .split("## Use the service with curl")
        .nth(1)
        .expect("the walk-through section");
    section
        .split("```sh\n")
        .nth(1)
        .and_then(|b| b.split("```").next())
        .expect("its sh block")
        .to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_readme_walkthrough_prints_what_it_documents() {
    let block = walkthrough();
    let expected: Vec<&str> = block
        .lines()
        .filter_map(|l| l.strip_prefix("# => "))
        .collect();
    assert!(expected.len() >= 5, "the walk-through documents its output");
    let models = tempfile::tempdir().expect("temp dir");
    let work = tempfile::tempdir().expect("temp dir");
    // The walk-through runs from the repository's top folder: give it its examples/.
    std::fs::create_dir(work.path().join("examples")).expect("mkdir");
    for name in ["train.json", "train.csv"] {
        std::fs::copy(
            format!("{}/examples/{name}", env!("CARGO_MANIFEST_DIR")),
            work.path().join("examples").join(name),
        )
        .expect("copy example");
    }
    let server = TestServer::start(models.path()).await;
    let host = server.base.trim_start_matches("http://").to_string();
    let script = block
        .replace("cargo run --release --", env!("CARGO_BIN_EXE_handover"))
        .replace("localhost:8080", &host);
    let output = tokio::process::Command::new("bash")
        .args(["-euo", "pipefail", "-c", &script])
        .current_dir(work.path())
        .output()
        .await
        .expect("bash runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "the walk-through failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let printed: Vec<&str> = stdout.lines().collect();
    assert_eq!(printed, expected, "README output differs");
    server.stop().await;
}

#[test]
fn examples_quickstart_is_the_readme_walkthrough() {
    let script = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/quickstart.sh"
    ))
    .expect("examples/quickstart.sh");
    let body = script
        .split_once("set -euo pipefail\n")
        .map(|(_, b)| b)
        .expect("the script sets -euo pipefail");
    assert_eq!(
        body,
        walkthrough(),
        "examples/quickstart.sh differs from README.md"
    );
}
