//! Credentials kept out of configuration files, run folders and logs.
//!
//! A configuration names a credential by a placeholder, `{SKYWATCH_NAME}`, in a
//! camera URL or an MQTT user name or password (Frigate's `{FRIGATE_…}`
//! convention). The stage that uses the value, and only at the moment it uses
//! it, reads it from the environment variable `SKYWATCH_NAME` or, under systemd,
//! from the credential of that name (`LoadCredential=SKYWATCH_NAME:/etc/…`, read
//! from `$CREDENTIALS_DIRECTORY`). Whatever is logged or written shows the
//! placeholder, and [`redact`] masks any password left in a URL.
//!
//! A password written in the file itself still works: the launcher moves it
//! into an environment variable of the stages ([`crate::PipelineConfig::without_secrets`])
//! and the run folder's copy of the configuration holds a placeholder instead.

use std::path::PathBuf;

/// Placeholders name variables that start with this.
pub const PREFIX: &str = "SKYWATCH_";

/// A credential that cannot be had.
#[derive(Debug, thiserror::Error)]
pub enum SecretError {
    /// A placeholder with no value in the environment or the credentials.
    #[error(
        "{what}: {{{name}}} has no value: set the environment variable {name}, or the systemd \
         credential {name} (LoadCredential={name}:FILE)"
    )]
    Missing {
        /// What needed it (a camera, the broker).
        what: String,
        /// The placeholder's name.
        name: String,
    },
    /// A systemd credential file that cannot be read.
    #[error("{what}: credential file {}: {source}", path.display())]
    Read {
        /// What needed it.
        what: String,
        /// The credential file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A `{` that no `}` closes.
    #[error("{what}: '{{{name}' is not closed by '}}'")]
    Unclosed {
        /// Where it was.
        what: String,
        /// The text after the `{`.
        name: String,
    },
}

/// Is `name` a placeholder name (`SKYWATCH_` and then `[A-Z0-9_]`)?
fn is_name(name: &str) -> bool {
    name.len() > PREFIX.len()
        && name.starts_with(PREFIX)
        && name
            .bytes()
            .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit() || b == b'_')
}

/// The placeholders of `text`, in order.
pub fn placeholders(text: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find('{') {
        let after = &rest[i + 1..];
        match after.find('}') {
            Some(j) if is_name(&after[..j]) => {
                out.push(&after[..j]);
                rest = &after[j + 1..];
            }
            _ => rest = after,
        }
    }
    out
}

/// The value of credential `name`: its environment variable, else its systemd
/// credential file (one trailing line break dropped); `None` when neither is set.
pub fn lookup(name: &str, what: &str) -> Result<Option<String>, SecretError> {
    if let Ok(v) = std::env::var(name) {
        return Ok(Some(v));
    }
    let Some(dir) = std::env::var_os("CREDENTIALS_DIRECTORY") else {
        return Ok(None);
    };
    let path = PathBuf::from(dir).join(name);
    match std::fs::read_to_string(&path) {
        Ok(v) => Ok(Some(
            v.strip_suffix('\n')
                .map(|v| v.strip_suffix('\r').unwrap_or(v))
                .unwrap_or(&v)
                .to_string(),
        )),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(SecretError::Read {
            what: what.to_string(),
            path,
            source,
        }),
    }
}

/// `text` with every `{SKYWATCH_…}` placeholder replaced by its value; `what`
/// (a configuration key such as `camera[0].path`) names it in errors. A value
/// is put in as it is: a placeholder inside a URL's user info must hold a value
/// that is valid there (percent-encoded where needed).
pub fn expand(text: &str, what: &str) -> Result<String, SecretError> {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(i) = rest.find('{') {
        out.push_str(&rest[..i]);
        let after = &rest[i + 1..];
        let end = after.find('}');
        let name = &after[..end.unwrap_or(after.len())];
        if !name.starts_with(PREFIX) || !is_name(name) {
            out.push('{');
            rest = after;
            continue;
        }
        let Some(end) = end else {
            return Err(SecretError::Unclosed {
                what: what.to_string(),
                name: name.to_string(),
            });
        };
        match lookup(name, what)? {
            Some(v) => out.push_str(&v),
            None => {
                return Err(SecretError::Missing {
                    what: what.to_string(),
                    name: name.to_string(),
                })
            }
        }
        rest = &after[end + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// Where the user info of the URL starting at `at` (its `scheme://`) ends:
/// (start of the user info, index of its `@`), when it has one.
fn userinfo(text: &str, scheme_end: usize) -> Option<(usize, usize)> {
    let start = scheme_end + 3;
    let authority_end = text[start..]
        .find(|c: char| matches!(c, '/' | '?' | '#') || c.is_whitespace() || c == '"' || c == '\'')
        .map_or(text.len(), |e| start + e);
    let at = text[start..authority_end].rfind('@')? + start;
    Some((start, at))
}

/// `text` with the password of every URL in it masked: `rtsp://admin:pw@cam/`
/// becomes `rtsp://admin:***@cam/`; a user info without a password (a token)
/// is masked whole.
pub fn redact(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut done = 0;
    let mut from = 0;
    while let Some(k) = text[from..].find("://") {
        let scheme_end = from + k;
        from = scheme_end + 3;
        let Some((start, at)) = userinfo(text, scheme_end) else {
            continue;
        };
        let info = &text[start..at];
        out.push_str(&text[done..start]);
        match info.split_once(':') {
            Some((user, _)) => {
                out.push_str(user);
                out.push_str(":***");
            }
            None => out.push_str("***"),
        }
        done = at;
        from = at;
    }
    out.push_str(&text[done..]);
    out
}

/// The password of a URL's user info when it is written out (not only
/// placeholders): its byte range in `url`.
pub fn literal_password(url: &str) -> Option<std::ops::Range<usize>> {
    let k = url.find("://")?;
    let (start, at) = userinfo(url, k)?;
    let colon = url[start..at].find(':')? + start;
    let pw = &url[colon + 1..at];
    if pw.is_empty() || is_placeholder_only(pw) {
        return None;
    }
    Some(colon + 1..at)
}

/// Is `v` nothing but placeholders?
pub fn is_placeholder_only(v: &str) -> bool {
    let mut rest = v;
    for p in placeholders(v) {
        let token = format!("{{{p}}}");
        match rest.strip_prefix(token.as_str()) {
            Some(r) => rest = r,
            None => return false,
        }
    }
    rest.is_empty() && !v.is_empty()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passwords_in_urls_are_masked_wherever_they_appear_in_a_text() {
        assert_eq!(
            redact("opening rtsp://admin:s3cr:et@10.0.0.5:554/stream1 failed"),
            "opening rtsp://admin:***@10.0.0.5:554/stream1 failed"
        );
        assert_eq!(
            redact("a=mqtts://tok@broker:8883 b=http://host/x@y"),
            "a=mqtts://***@broker:8883 b=http://host/x@y"
        );
        assert_eq!(redact("rtsp://cam/stream"), "rtsp://cam/stream");
        assert_eq!(
            redact("\"rtsp://u:p@a/\" and \"rtsp://v:q@b/\""),
            "\"rtsp://u:***@a/\" and \"rtsp://v:***@b/\""
        );
        assert_eq!(redact("no url: here"), "no url: here");
    }

    #[test]
    fn placeholders_take_their_value_from_the_environment_or_a_systemd_credential() {
        // Names of this test only: the environment is the process's.
        std::env::set_var("SKYWATCH_TEST_EXPAND_PW", "pa55");
        assert_eq!(
            expand(
                "rtsp://viewer:{SKYWATCH_TEST_EXPAND_PW}@cam/1",
                "camera[0].path"
            )
            .unwrap(),
            "rtsp://viewer:pa55@cam/1"
        );
        // Braces that are not placeholders are left alone.
        assert_eq!(expand("a{b}c{", "k").unwrap(), "a{b}c{");
        let e = expand("x{SKYWATCH_TEST_EXPAND_NONE}", "mqtt.password").unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("mqtt.password") && msg.contains("SKYWATCH_TEST_EXPAND_NONE"),
            "{msg}"
        );
        let e = expand("x{SKYWATCH_TEST_EXPAND_PW", "k").unwrap_err();
        assert!(matches!(e, SecretError::Unclosed { .. }), "{e}");
        assert!(is_placeholder_only("{SKYWATCH_A}{SKYWATCH_B}"));
        assert!(!is_placeholder_only("x{SKYWATCH_A}"));
        assert_eq!(
            literal_password("rtsp://u:pw@h/").map(|r| &"rtsp://u:pw@h/"[r]),
            Some("pw")
        );
        assert_eq!(literal_password("rtsp://u:{SKYWATCH_P}@h/"), None);
        assert_eq!(literal_password("rtsp://h/"), None);
    }

    #[test]
    fn a_systemd_credential_file_is_read_without_its_line_break() {
        let dir = std::env::temp_dir().join(format!("skyw-cred-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("SKYWATCH_TEST_CRED_ONLY"), "from-file\n").unwrap();
        // Only read when the variable itself is not set.
        let prev = std::env::var_os("CREDENTIALS_DIRECTORY");
        std::env::set_var("CREDENTIALS_DIRECTORY", &dir);
        let v = lookup("SKYWATCH_TEST_CRED_ONLY", "k").unwrap();
        match prev {
            Some(p) => std::env::set_var("CREDENTIALS_DIRECTORY", p),
            None => std::env::remove_var("CREDENTIALS_DIRECTORY"),
        }
        assert_eq!(v.as_deref(), Some("from-file"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
