//! `config/server.toml`, the commented reference of every `ServerConfig` field, parses as
//! `planner_server serve --config` reads it, names every field, and its values are the
//! defaults. Lines starting with `#= ` are the optional settings (off by default): with them
//! un-commented the file must parse too, and then name every optional field as well.

use planner_server::server::ServerConfig;

fn example() -> String {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/server.toml");
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Every key path of a TOML table (`plan.intrinsics.fx`, ...).
fn key_paths(value: &toml::Value, prefix: &str, out: &mut Vec<String>) {
    if let toml::Value::Table(table) = value {
        for (k, v) in table {
            let path = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            key_paths(v, &path, out);
            out.push(path);
        }
    }
}

#[test]
fn the_example_holds_every_field_at_its_default() {
    let text = example();
    let parsed: ServerConfig = toml::from_str(&text).expect("config/server.toml parses");
    let defaults = ServerConfig::default();
    assert_eq!(
        serde_json::to_value(&parsed).expect("json"),
        serde_json::to_value(&defaults).expect("json"),
        "config/server.toml's values differ from ServerConfig::default()"
    );
    let mut wanted = Vec::new();
    key_paths(
        &toml::Value::try_from(&defaults).expect("toml"),
        "",
        &mut wanted,
    );
    let mut present = Vec::new();
    key_paths(&toml::from_str(&text).expect("toml"), "", &mut present);
    let missing: Vec<&String> = wanted.iter().filter(|k| !present.contains(k)).collect();
    assert!(
        missing.is_empty(),
        "config/server.toml lacks {missing:?}; the defaults are:\n{}",
        toml::to_string(&defaults).unwrap_or_default()
    );
}

#[test]
fn the_optional_settings_parse_and_cover_every_optional_field() {
    let text: String = example()
        .lines()
        .map(|l| l.strip_prefix("#= ").unwrap_or(l))
        .collect::<Vec<_>>()
        .join("\n");
    let parsed: ServerConfig = toml::from_str(&text).expect("with the optional settings");
    assert!(parsed.server_id.is_some());
    assert!(parsed.plan.start_view.is_some() && parsed.plan.num_views.is_some());
    assert!(
        parsed.plan.allowed.is_none(),
        "reachability is not configured by hand"
    );
    let access = parsed.access.expect("the [access] example");
    assert!(access.credentials.is_some());
    assert!(!access.robots.is_empty() && !access.monitors.is_empty() && !access.servers.is_empty());
    let tls = parsed.tls.expect("the [tls] example");
    assert!(tls.root_ca.is_some());
}

#[test]
fn a_misspelt_field_is_refused() {
    let text = example().replacen("gpu_slots", "gpu_slot", 1);
    let err = toml::from_str::<ServerConfig>(&text).expect_err("unknown field");
    assert!(err.to_string().contains("gpu_slot"), "{err}");
}
