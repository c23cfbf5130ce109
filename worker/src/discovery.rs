//! Finding the coordinator through its address file (`--coordinator-file PATH`).
//!
//! The coordinator (`serve --address-file PATH`) writes, atomically,
//! `{"url": "http://HOST:PORT", "epoch": N, "pid": P, "started": "..."}`. The worker reads it
//! at start (waiting for it to appear), and again after every failed call, so a coordinator
//! resubmitted on another node (new URL, higher epoch) is found without restarting workers.

use std::path::Path;

/// The parts of the address file the worker uses.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Address {
    /// Coordinator URL.
    pub url: String,
    /// Run epoch (0 if absent).
    pub epoch: u64,
}

/// Why the address file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum AddressError {
    /// The file does not exist (yet).
    #[error("{0} does not exist (yet)")]
    Missing(String),
    /// The file exists but cannot be read.
    #[error("reading {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a flat JSON object with a string `url`.
    #[error("{path}: {reason}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
}

/// Reads and parses the address file.
///
/// # Errors
/// See [`AddressError`].
pub fn read_address(path: &Path) -> Result<Address, AddressError> {
    let p = path.display().to_string();
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Err(AddressError::Missing(p)),
        Err(source) => return Err(AddressError::Io { path: p, source }),
    };
    parse_address(&text).map_err(|reason| AddressError::Invalid { path: p, reason })
}

/// Parses the address file's text: a flat JSON object whose `url` is a string and whose
/// `epoch`, if present, is a non-negative integer (other members are skipped).
///
/// # Errors
/// A message saying what is malformed.
pub fn parse_address(text: &str) -> Result<Address, String> {
    let members = parse_flat_object(text)?;
    let mut url = None;
    let mut epoch = 0;
    for (k, v) in members {
        match (k.as_str(), v) {
            ("url", Value::Str(s)) => url = Some(s),
            ("url", _) => return Err("\"url\" is not a string".into()),
            ("epoch", Value::Num(n)) => {
                epoch = n
                    .parse::<u64>()
                    .map_err(|_| format!("\"epoch\" {n} is not a non-negative integer"))?
            }
            ("epoch", _) => return Err("\"epoch\" is not a number".into()),
            _ => {}
        }
    }
    let url = url.ok_or("no \"url\" member")?;
    if !(url.starts_with("http://") || url.starts_with("https://")) {
        return Err(format!("\"url\" {url:?} is not an http:// or https:// URL"));
    }
    Ok(Address { url, epoch })
}

enum Value {
    Str(String),
    Num(String),
    Other,
}

/// A minimal parser for one flat JSON object (string, number, true/false/null values).
fn parse_flat_object(text: &str) -> Result<Vec<(String, Value)>, String> {
    let mut c = text.trim().chars().peekable();
    let mut out = Vec::new();
    let skip_ws = |c: &mut std::iter::Peekable<std::str::Chars>| {
        while c.peek().is_some_and(|ch| ch.is_whitespace()) {
            c.next();
        }
    };
    let string = |c: &mut std::iter::Peekable<std::str::Chars>| -> Result<String, String> {
        if c.next() != Some('"') {
            return Err("expected a string".into());
        }
        let mut s = String::new();
        loop {
            match c.next() {
                None => return Err("unterminated string".into()),
                Some('"') => return Ok(s),
                Some('\\') => match c.next() {
                    Some('n') => s.push('\n'),
                    Some('t') => s.push('\t'),
                    Some('u') => {
                        let hex: String = (0..4).filter_map(|_| c.next()).collect();
                        let cp = u32::from_str_radix(&hex, 16).map_err(|_| "bad \\u escape")?;
                        s.push(char::from_u32(cp).unwrap_or('\u{fffd}'));
                    }
                    Some(ch) => s.push(ch),
                    None => return Err("unterminated escape".into()),
                },
                Some(ch) => s.push(ch),
            }
        }
    };
    if c.next() != Some('{') {
        return Err("not a JSON object".into());
    }
    skip_ws(&mut c);
    if c.peek() == Some(&'}') {
        return Ok(out);
    }
    loop {
        skip_ws(&mut c);
        let k = string(&mut c)?;
        skip_ws(&mut c);
        if c.next() != Some(':') {
            return Err(format!("expected ':' after {k:?}"));
        }
        skip_ws(&mut c);
        let v = match c.peek() {
            Some('"') => Value::Str(string(&mut c)?),
            Some(ch) if ch.is_ascii_digit() || *ch == '-' => {
                let mut n = String::new();
                while c
                    .peek()
                    .is_some_and(|ch| ch.is_ascii_digit() || "+-.eE".contains(*ch))
                {
                    n.push(c.next().unwrap_or('0'));
                }
                Value::Num(n)
            }
            Some(_) => {
                let w: String =
                    std::iter::from_fn(|| c.next_if(|ch| ch.is_ascii_alphabetic())).collect();
                if !matches!(w.as_str(), "true" | "false" | "null") {
                    return Err(format!("unsupported value for {k:?}"));
                }
                Value::Other
            }
            None => return Err("truncated".into()),
        };
        out.push((k, v));
        skip_ws(&mut c);
        match c.next() {
            Some(',') => continue,
            Some('}') => break,
            _ => return Err("expected ',' or '}'".into()),
        }
    }
    skip_ws(&mut c);
    if c.next().is_some() {
        return Err("trailing characters after the object".into());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_coordinator_format() {
        let a = parse_address(
            "{\"url\":\"http://node12:50051\",\"epoch\":3,\"pid\":4242,\"started\":\"2026-12-12T13:32:36.000Z\"}\n",
        )
        .unwrap();
        assert_eq!(
            a,
            Address {
                url: "http://node12:50051".into(),
                epoch: 3
            }
        );
        let b =
            parse_address(" { \"epoch\" : 0 , \"x\": null, \"url\" : \"https://h:1\" } ").unwrap();
        assert_eq!(b.url, "https://h:1");
    }

    #[test]
    fn rejects_malformed_files() {
        for bad in [
            "",
            "{",
            "{\"url\": 5}",
            "{\"epoch\": 1}",
            "{\"url\": \"ftp://x\"}",
            "{\"url\": \"http://x\", \"epoch\": -1}",
            "{\"url\": \"http://x\"} trailing",
            "[\"http://x\"]",
        ] {
            assert!(parse_address(bad).is_err(), "{bad:?} accepted");
        }
        let missing = read_address(Path::new("/nonexistent/shearfarm/coordinator.addr"));
        assert!(matches!(missing, Err(AddressError::Missing(_))));
    }
}
