//! The house rules: the README stays a manual whose examples run, the documents
//! link to files that exist, the crates keep their layers and no source file
//! outgrows a reader.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use skywatch_config::PipelineConfig;

fn root() -> PathBuf {
    skywatch_e2e::repo_root()
}

fn read(rel: &str) -> String {
    std::fs::read_to_string(root().join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

/// Files under `dir` (relative to the root) whose name ends with `ext`.
fn files(dir: &str, ext: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![root().join(dir)];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap_or_else(|e| panic!("{}: {e}", d.display())) {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().to_string();
            if p.is_dir() {
                if name != "target" && !name.starts_with('.') {
                    stack.push(p);
                }
            } else if name.ends_with(ext) {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// The fenced blocks of `lang` in a markdown text.
fn fenced(text: &str, lang: &str) -> Vec<String> {
    let open = format!("```{lang}");
    let mut out = Vec::new();
    let mut cur: Option<String> = None;
    for line in text.lines() {
        match &mut cur {
            None if line.trim_end() == open => cur = Some(String::new()),
            Some(_) if line.starts_with("```") => out.push(cur.take().unwrap()),
            Some(block) => {
                block.push_str(line);
                block.push('\n');
            }
            None => {}
        }
    }
    out
}

#[test]
fn the_readme_is_a_manual_of_at_most_300_lines() {
    let n = read("README.md").lines().count();
    assert!(n <= 300, "README.md has {n} lines; detail belongs in docs/");
}

#[test]
fn every_pipeline_file_in_the_readme_is_accepted_as_it_stands() {
    let blocks = fenced(&read("README.md"), "toml");
    assert!(!blocks.is_empty(), "the README shows no pipeline file");
    for (i, b) in blocks.iter().enumerate() {
        if let Err(e) = PipelineConfig::from_toml(b, &format!("README.md toml block {i}")) {
            panic!("{e}\n{b}");
        }
    }
}

#[test]
fn every_relative_link_in_the_documents_points_at_a_file_that_exists() {
    let mut docs = vec![
        root().join("README.md"),
        root().join("CHANGELOG.md"),
        root().join("CODE_STYLE.md"),
    ];
    docs.extend(files("docs", ".md"));
    let mut broken = Vec::new();
    let mut checked = 0;
    for doc in &docs {
        let text = std::fs::read_to_string(doc).unwrap();
        let mut rest = text.as_str();
        while let Some(i) = rest.find("](") {
            rest = &rest[i + 2..];
            let Some(end) = rest.find(')') else { break };
            let target = &rest[..end];
            rest = &rest[end..];
            if target.contains("://") || target.starts_with('#') || target.starts_with("mailto:") {
                continue;
            }
            let file = target.split('#').next().unwrap_or(target);
            checked += 1;
            if !doc.parent().unwrap().join(file).exists() {
                broken.push(format!(
                    "{}: {target}",
                    doc.strip_prefix(root()).unwrap().display()
                ));
            }
        }
    }
    assert!(
        checked > 20,
        "only {checked} links found: is the parser right?"
    );
    assert!(
        broken.is_empty(),
        "links to missing files:\n{}",
        broken.join("\n")
    );
}

/// Layer of each skywatch crate (0: the contract, 1: the method, 2: runtime and
/// event payloads, 3: processes and tools), as docs/architecture.md draws them.
fn layer(name: &str, path: &Path) -> u32 {
    match name {
        "skywatch-contract" => 0,
        "skywatch-runtime" | "skywatch-config" | "skywatch-media" | "skywatch-http"
        | "skywatch-stage" | "skywatch-events" => 2,
        _ if path.starts_with(root().join("shared")) => 1,
        _ => 3,
    }
}

#[test]
fn crates_depend_only_on_lower_layers_and_the_method_never_on_shared_memory() {
    let ws: toml::Table = toml::from_str(&read("Cargo.toml")).unwrap();
    let members = ws["workspace"]["members"].as_array().unwrap();
    let mut crates = BTreeMap::new();
    for m in members {
        let dir = root().join(m.as_str().unwrap());
        let manifest: toml::Table =
            toml::from_str(&std::fs::read_to_string(dir.join("Cargo.toml")).unwrap()).unwrap();
        let name = manifest["package"]["name"].as_str().unwrap().to_string();
        let deps: Vec<String> = manifest
            .get("dependencies")
            .and_then(|d| d.as_table())
            .map(|d| d.keys().cloned().collect())
            .unwrap_or_default();
        crates.insert(name, (dir, deps));
    }
    let mut wrong = Vec::new();
    for (name, (dir, deps)) in &crates {
        if dir.ends_with("tests") || dir.ends_with("benches") {
            continue;
        }
        let l = layer(name, dir);
        for d in deps {
            if let Some((ddir, _)) = crates.get(d) {
                let dl = layer(d, ddir);
                // Within layers 1 and 2 a crate may use another of its layer.
                let ok = if l == 0 || l == 3 { dl < l } else { dl <= l };
                if !ok || (l == 0 && d.starts_with("skywatch")) {
                    wrong.push(format!("{name} (layer {l}) depends on {d} (layer {dl})"));
                }
            } else if l == 1 && d == "iceoryx2" {
                wrong.push(format!("{name} (layer 1, the method) depends on iceoryx2"));
            }
        }
    }
    assert!(crates.len() > 15, "only {} crates read", crates.len());
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}

#[test]
fn no_source_file_in_shared_or_processes_is_over_1000_lines() {
    let mut long = Vec::new();
    for dir in ["shared", "processes"] {
        for f in files(dir, ".rs") {
            let n = std::fs::read_to_string(&f).unwrap().lines().count();
            if n > 1000 {
                long.push(format!(
                    "{}: {n}",
                    f.strip_prefix(root()).unwrap().display()
                ));
            }
        }
    }
    assert!(
        long.is_empty(),
        "split these by concept:\n{}",
        long.join("\n")
    );
}

/// Every key path of a TOML table (`section.key`, arrays of tables by their
/// first element), sorted.
fn key_paths(t: &toml::Table, prefix: &str, out: &mut Vec<String>) {
    for (k, v) in t {
        let path = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(sub) => key_paths(sub, &path, out),
            _ => out.push(path),
        }
    }
}

#[test]
fn the_reference_configuration_lists_every_key_at_its_default() {
    let path = root().join("launch/configs/reference.toml");
    let default = PipelineConfig::default();
    let generated = toml::to_string_pretty(&default).unwrap();
    if std::env::var_os("SKYWATCH_WRITE_REFERENCE").is_some() {
        let head = "# Every key of a pipeline file at its default value, as the code defines it\n\
                    # (checked by tests/tests/house.rs; SKYWATCH_WRITE_REFERENCE=1 rewrites it).\n\
                    # What each key means, and its range: docs/configuration.md.\n\n";
        std::fs::write(&path, format!("{head}{generated}")).unwrap();
    }
    let text = std::fs::read_to_string(&path).unwrap();
    let parsed = PipelineConfig::from_toml(&text, "launch/configs/reference.toml")
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(parsed, default, "reference.toml differs from the defaults");
    let (mut want, mut have) = (Vec::new(), Vec::new());
    key_paths(&toml::from_str(&generated).unwrap(), "", &mut want);
    key_paths(&toml::from_str(&text).unwrap(), "", &mut have);
    let missing: Vec<&String> = want.iter().filter(|k| !have.contains(k)).collect();
    assert!(
        missing.is_empty(),
        "keys missing from reference.toml: {missing:?}"
    );
}

/// The key paths a row of a configuration table documents: its first cell's
/// names, each either a full path or a key of the first name's section
/// (`` `supervisor.watchdog_s`, `watchdog_grace_s` ``).
fn row_keys(row: &str) -> Vec<String> {
    let first = row.split('|').nth(1).unwrap_or("");
    let names: Vec<&str> = first.split('`').skip(1).step_by(2).collect();
    let section = names
        .first()
        .and_then(|n| n.rsplit_once('.'))
        .map(|(s, _)| s.to_string())
        .unwrap_or_default();
    names
        .iter()
        .flat_map(|n| n.split([' ', ',', '/']))
        .filter(|p| !p.is_empty())
        .map(|p| {
            if p.contains('.') || section.is_empty() {
                p.to_string()
            } else {
                format!("{section}.{p}")
            }
        })
        .collect()
}

#[test]
fn every_configuration_key_is_documented_exactly_once() {
    let generated = toml::to_string_pretty(&PipelineConfig::default()).unwrap();
    let mut keys = Vec::new();
    key_paths(&toml::from_str(&generated).unwrap(), "", &mut keys);
    let doc = read("docs/configuration.md");
    let rows: Vec<Vec<String>> = doc
        .lines()
        .filter(|l| l.starts_with("| `"))
        .map(row_keys)
        .collect();
    let mut wrong = Vec::new();
    for k in keys.iter().filter(|k| k.as_str() != "camera") {
        let n = rows.iter().filter(|r| r.contains(k)).count();
        if n != 1 {
            wrong.push(format!("{k}: documented {n} times"));
        }
    }
    // Documented keys the code does not know.
    for r in &rows {
        for k in r {
            if !keys.contains(k) {
                wrong.push(format!("{k}: documented but not a key"));
            }
        }
    }
    assert!(keys.len() > 100, "only {} keys", keys.len());
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    // The cameras are documented by example; every example must parse.
    let cameras: Vec<String> = fenced(&doc, "toml")
        .into_iter()
        .filter(|b| b.contains("[[camera]]"))
        .collect();
    assert!(
        !cameras.is_empty(),
        "docs/configuration.md shows no [[camera]]"
    );
    for b in &cameras {
        PipelineConfig::from_toml(b, "docs/configuration.md")
            .unwrap_or_else(|e| panic!("{e}\n{b}"));
    }
}

#[test]
fn the_skywatch_commands_never_import_each_other() {
    let dir = root().join("processes/skywatch/src/commands");
    let mut wrong = Vec::new();
    let mut seen = 0;
    for f in files("processes/skywatch/src/commands", ".rs") {
        let rel = f.strip_prefix(&dir).unwrap();
        // The command a file belongs to: its folder, or its own name.
        let own = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy()
            .trim_end_matches(".rs")
            .to_string();
        if own == "mod" {
            continue;
        }
        seen += 1;
        let text = std::fs::read_to_string(&f).unwrap();
        for (i, line) in text.lines().enumerate() {
            let l = line.trim_start();
            if l.starts_with("//") {
                continue;
            }
            let other = l.contains("crate::commands::")
                && !l.contains(&format!("crate::commands::{own}"))
                || l.contains("super::super::");
            if other {
                wrong.push(format!("{}:{}: {l}", rel.display(), i + 1));
            }
        }
    }
    assert!(seen > 10, "only {seen} command files found");
    assert!(
        wrong.is_empty(),
        "commands share code through datasets/, supervisor, summary:\n{}",
        wrong.join("\n")
    );
}

#[test]
fn every_shared_crate_asks_for_documentation_of_its_public_items() {
    let mut missing = Vec::new();
    let mut seen = 0;
    for entry in std::fs::read_dir(root().join("shared")).unwrap() {
        let lib = entry.unwrap().path().join("src/lib.rs");
        if !lib.exists() {
            continue;
        }
        seen += 1;
        let text = std::fs::read_to_string(&lib).unwrap();
        if !text.lines().any(|l| l.trim() == "#![warn(missing_docs)]") {
            missing.push(lib.strip_prefix(root()).unwrap().display().to_string());
        }
    }
    assert!(seen > 10, "only {seen} shared crates found");
    assert!(
        missing.is_empty(),
        "without #![warn(missing_docs)]: {missing:?}"
    );
}
