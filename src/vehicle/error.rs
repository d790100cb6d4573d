//! Errors of description files (vehicle, gains, trajectories): one line naming the field and the reason.

use std::fmt;

/// A description file that cannot be used, with the field it is about.
///
/// Displayed as one line: `line 12, column 3: field `arms[0].links[1].mass`: must be positive (got -0.1)`.
/// The caller prefixes the file name (the library never sees paths).
#[derive(Debug, Clone, PartialEq)]
pub struct DescError {
    /// Dotted path of the field, e.g. `arms[0].links[1].mass`; empty for the whole document.
    pub field: String,
    /// Why it is rejected.
    pub reason: String,
    /// 1-based line and column in the source text, when the parser knows them.
    pub location: Option<(usize, usize)>,
}

impl DescError {
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: reason.into(),
            location: None,
        }
    }
}

impl fmt::Display for DescError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some((line, col)) = self.location {
            write!(f, "line {line}, column {col}: ")?;
        }
        if self.field.is_empty() {
            write!(f, "{}", self.reason)
        } else {
            write!(f, "field `{}`: {}", self.field, self.reason)
        }
    }
}

impl std::error::Error for DescError {}

/// Parses TOML into `T`, keeping the path of the offending field and its line.
pub fn parse_toml<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, DescError> {
    let de = toml::Deserializer::parse(text).map_err(|e| toml_error(text, "", &e))?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let path = if path == "." { String::new() } else { path };
        toml_error(text, &path, e.inner())
    })
}

fn toml_error(text: &str, path: &str, e: &toml::de::Error) -> DescError {
    // toml's Display is a multi-line snippet; we want one line.
    let reason = e.message().trim().replace('\n', " ");
    let location = e.span().map(|span| line_col(text, span.start));
    DescError {
        field: path.to_string(),
        reason,
        location,
    }
}

fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |s| s.chars().count()) + 1;
    (line, col)
}

/// Small validation helpers, each returning the error for `field`.
pub(crate) fn positive(field: &str, v: f64) -> Result<f64, DescError> {
    if !v.is_finite() {
        Err(DescError::new(
            field,
            format!("must be a finite number (got {v})"),
        ))
    } else if v <= 0.0 {
        Err(DescError::new(field, format!("must be positive (got {v})")))
    } else {
        Ok(v)
    }
}

pub(crate) fn non_negative(field: &str, v: f64) -> Result<f64, DescError> {
    if !v.is_finite() {
        Err(DescError::new(
            field,
            format!("must be a finite number (got {v})"),
        ))
    } else if v < 0.0 {
        Err(DescError::new(
            field,
            format!("must not be negative (got {v})"),
        ))
    } else {
        Ok(v)
    }
}

pub(crate) fn finite(field: &str, v: f64) -> Result<f64, DescError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(DescError::new(
            field,
            format!("must be a finite number (got {v})"),
        ))
    }
}

pub(crate) fn ordered(field_lo: &str, lo: f64, field_hi: &str, hi: f64) -> Result<(), DescError> {
    finite(field_lo, lo)?;
    finite(field_hi, hi)?;
    if lo < hi {
        Ok(())
    } else {
        Err(DescError::new(
            field_lo,
            format!("limits out of order: {field_lo} = {lo} must be below {field_hi} = {hi}"),
        ))
    }
}
