//! Where a campaign field is in its file: errors of a campaign file name the file, the line
//! and show it ([`in_file`]).
//!
//! Parse errors come with the `toml` crate's own position and snippet; validation errors
//! ([`CampaignError::Invalid`], after deserialising) carry only the dotted field path
//! (`lease.ttl_s`, `variants[1].preset`), which [`locate`] finds in the document by the spans
//! of `toml`'s span-preserving parse ([`toml::de::DeTable`]).

use super::CampaignError;
use std::path::Path;
use toml::de::{DeTable, DeValue};

/// A position in the campaign file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Location {
    /// 1-based line.
    pub line: usize,
    /// 1-based column (in characters).
    pub col: usize,
    /// The text of that line.
    pub text: String,
}

/// Splits `variants[1].measure.step` into `[("variants", Some(1)), ("measure", None), ...]`.
fn components(field: &str) -> Vec<(&str, Option<usize>)> {
    field
        .split('.')
        .filter(|s| !s.is_empty())
        .map(|c| match c.split_once('[') {
            Some((name, rest)) => (name, rest.trim_end_matches(']').parse().ok()),
            None => (c, None),
        })
        .collect()
}

fn location(text: &str, offset: usize) -> Location {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let line_end = text[offset..].find('\n').map_or(text.len(), |i| offset + i);
    Location {
        line: before.matches('\n').count() + 1,
        col: text[line_start..offset].chars().count() + 1,
        text: text[line_start..line_end]
            .trim_end_matches('\r')
            .to_string(),
    }
}

/// The position of `field` (a dotted path with `[i]` indices, as in
/// [`CampaignError::Invalid`]) in the TOML document `text`: the key of the deepest component
/// found (so a field left at its default points at its table). `None` when the document does
/// not parse or not even the first component is in it.
pub fn locate(text: &str, field: &str) -> Option<Location> {
    let doc = DeTable::parse(text).ok()?;
    let mut table: &DeTable<'_> = doc.get_ref();
    let mut best: Option<usize> = None;
    for (name, index) in components(field) {
        let Some((key, value)) = table.iter().find(|(k, _)| k.get_ref().as_ref() == name) else {
            break;
        };
        best = Some(key.span().start);
        let mut value: &DeValue<'_> = value.get_ref();
        if let (Some(i), DeValue::Array(items)) = (index, value) {
            match items.get(i) {
                Some(item) => {
                    best = Some(item.span().start);
                    value = item.get_ref();
                }
                None => break,
            }
        }
        match value {
            DeValue::Table(t) => table = t,
            _ => break,
        }
    }
    best.map(|o| location(text, o))
}

/// A campaign error of the file `path` (whose text is `text`) with the file named and, for a
/// field error, its line shown: `campaign.toml:12:1: campaign field `lease.ttl_s`: must be
/// positive` and the line below it.
pub fn in_file(path: &Path, text: Option<&str>, e: CampaignError) -> CampaignError {
    let message = match &e {
        CampaignError::File { .. } | CampaignError::Read { .. } => return e,
        CampaignError::Parse(p) => {
            // toml's message already shows the line and a caret; put the file first.
            let at = p
                .span()
                .zip(text)
                .map(|(s, t)| location(t, s.start))
                .map(|l| format!(":{}:{}", l.line, l.col))
                .unwrap_or_default();
            return CampaignError::File {
                path: path.to_owned(),
                at,
                message: format!("{}", p).trim_end().to_string(),
            };
        }
        CampaignError::Invalid { field, .. } => (field.clone(), e.to_string()),
    };
    let (field, message) = message;
    match text.and_then(|t| locate(t, &field)) {
        Some(l) => CampaignError::File {
            path: path.to_owned(),
            at: format!(":{}:{}", l.line, l.col),
            message: format!(
                "{message}\n{:>5} | {}\n(edit that line and run again)",
                l.line, l.text
            ),
        },
        None => CampaignError::File {
            path: path.to_owned(),
            at: String::new(),
            message: format!("{message} (the field is not in the file: add it)"),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = "name = \"c\"\nseed = 3\n\n[lease]\nttl_s = -1.0\n\n[[variants]]\nname = \"a\"\npreset = \"basic-0.02\"\n\n[[variants]]\nname = \"b\"\npreset = \"nope\"\n";

    #[test]
    fn fields_are_found_by_their_dotted_path() {
        let l = locate(TEXT, "lease.ttl_s").unwrap();
        assert_eq!((l.line, l.col, l.text.as_str()), (5, 1, "ttl_s = -1.0"));
        let l = locate(TEXT, "variants[1].preset").unwrap();
        assert_eq!((l.line, l.text.as_str()), (13, "preset = \"nope\""));
        // A field at its default points at its table; an absent table at nothing.
        assert_eq!(locate(TEXT, "lease.max_attempts").unwrap().line, 4);
        assert_eq!(locate(TEXT, "output.dir"), None);
        assert_eq!(locate("not toml = = 1", "name"), None);
    }

    /// The acceptance test of the item 6: a validation error of a campaign file names
    /// the file and the line, and shows the line.
    #[test]
    fn validation_errors_show_the_offending_line() {
        let text = TEXT.replace("\"nope\"", "\"basic-0.1\"");
        let c = crate::campaign::Campaign::from_toml(&text).unwrap();
        let e = c.validate().unwrap_err();
        let e = in_file(Path::new("my.toml"), Some(&text), e).to_string();
        assert!(
            e.starts_with("my.toml:5:1: campaign field `lease.ttl_s`"),
            "{e}"
        );
        assert!(e.contains("    5 | ttl_s = -1.0"), "{e}");
        // The unknown preset of the second variant (checked before the lease).
        let e = crate::campaign::Campaign::from_toml(TEXT)
            .unwrap()
            .validate()
            .unwrap_err();
        let e = in_file(Path::new("my.toml"), Some(TEXT), e).to_string();
        assert!(e.starts_with("my.toml:13:"), "{e}");
        assert!(e.contains("   13 | preset = \"nope\""), "{e}");
        // A syntax error: the file first, then toml's own line and caret.
        let bad = "name = \"c\"\nseed = \n";
        let e = crate::campaign::Campaign::from_toml(bad).unwrap_err();
        let e = in_file(Path::new("my.toml"), Some(bad), e).to_string();
        assert!(e.starts_with("my.toml:2:"), "{e}");
        assert!(e.contains("seed ="), "{e}");
    }
}
