//! Routes and `openapi.yaml` agree: every route of the server is in the spec with the same
//! method and path, and nothing else is. (Response bodies are checked against the spec by
//! every request the other tests make.)

use std::collections::BTreeSet;

use handover::server::problem::Kind;
use handover::server::routes;

use crate::support::spec;

#[test]
fn every_route_is_in_the_spec_and_nothing_else() {
    let doc = &spec().doc;
    assert_eq!(doc["openapi"].as_str().map(|v| &v[..3]), Some("3.1"));
    let mut documented = BTreeSet::new();
    for (path, item) in doc["paths"].as_object().expect("paths") {
        for method in ["get", "post", "put", "patch", "delete", "head", "options"] {
            if item.get(method).is_some() {
                documented.insert((method.to_ascii_uppercase(), path.clone()));
            }
        }
    }
    let table = routes::table();
    let served: BTreeSet<(String, String)> = table
        .iter()
        .map(|r| (r.method.to_string(), r.path.to_string()))
        .collect();
    assert_eq!(served.len(), table.len(), "a route is listed twice");
    assert_eq!(
        served.difference(&documented).collect::<Vec<_>>(),
        Vec::<&(String, String)>::new(),
        "served but not documented"
    );
    assert_eq!(
        documented.difference(&served).collect::<Vec<_>>(),
        Vec::<&(String, String)>::new(),
        "documented but not served"
    );
}

#[test]
fn every_operation_documents_its_errors_as_problems() {
    let doc = &spec().doc;
    for (path, item) in doc["paths"].as_object().expect("paths") {
        for (method, op) in item.as_object().expect("path item") {
            let Some(responses) = op.get("responses").and_then(|r| r.as_object()) else {
                continue;
            };
            assert!(
                op.get("operationId").is_some(),
                "{method} {path}: no operationId"
            );
            for (status, response) in responses {
                if !status.starts_with('4') && !status.starts_with('5') {
                    continue;
                }
                let response = match response.get("$ref").and_then(|r| r.as_str()) {
                    Some(r) => doc.pointer(r.trim_start_matches('#')).expect("ref"),
                    None => response,
                };
                assert!(
                    response["content"]
                        .get("application/problem+json")
                        .is_some(),
                    "{method} {path} {status}: not application/problem+json"
                );
            }
        }
    }
}

#[test]
fn the_problem_kinds_are_the_specs() {
    let documented: BTreeSet<String> = spec().doc["components"]["schemas"]["Problem"]["properties"]
        ["type"]["enum"]
        .as_array()
        .expect("the Problem type is an enum")
        .iter()
        .map(|v| v.as_str().expect("a string").to_string())
        .collect();
    let served: BTreeSet<String> = Kind::ALL
        .iter()
        .map(|k| format!("urn:handover:problem:{}", k.name()))
        .collect();
    assert_eq!(served.len(), Kind::ALL.len(), "a kind is listed twice");
    assert_eq!(served, documented);
    let table = spec().doc["components"]["schemas"]["Problem"]["description"]
        .as_str()
        .expect("description");
    for kind in Kind::ALL {
        assert!(
            table.contains(&format!("| `{}` |", kind.name())),
            "{} is not in the table of kinds",
            kind.name()
        );
    }
}
