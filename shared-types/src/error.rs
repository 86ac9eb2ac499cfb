//! The one error type of `riskplan-types`.
//!
//! Every message says *where* the problem is (a field path such as
//! `objects[3].shape.radius`, a CSV line and column, a byte offset in a binary
//! stream) and *what* is wrong, so that a user can fix the input file.

use std::path::Path;

/// Errors of the file formats, the geometry checks and the point cloud.
#[derive(Debug, thiserror::Error)]
pub enum TypesError {
    /// A field of a JSON document (or of a settings struct) has an invalid value.
    ///
    /// Display: ``scenario field `objects[3].shape.radius`: must be > 0, got -1``.
    #[error("{what} field `{path}`: {message}")]
    Field {
        /// Which document or settings struct, e.g. `scenario`, `risk-map`, `point settings`.
        what: &'static str,
        /// Field path inside it, e.g. `objects[3].shape.radius`.
        path: String,
        /// What is wrong, with the offending value.
        message: String,
    },

    /// A line of a CSV point cloud is malformed.
    ///
    /// Display: `CSV line 17, column 2 (y): not a number: "abc"`.
    #[error("CSV line {line}{}: {message}", column_text(*column, column_name))]
    Csv {
        /// 1-based line number.
        line: usize,
        /// 1-based column number, if the error is in one column.
        column: Option<usize>,
        /// Name of that column from the header (`x`, `y`, `risk`, `class`).
        column_name: Option<String>,
        /// What is wrong.
        message: String,
    },

    /// A JSON document could not be parsed (syntax, a missing key, an unknown
    /// shape `type`, ...). serde_json's message carries line and column.
    #[error("{what}: invalid JSON: {source}")]
    Json {
        /// Which document, e.g. `scenario`, `risk-map`, `trajectory`.
        what: &'static str,
        /// serde_json's error (with line and column).
        #[source]
        source: serde_json::Error,
    },

    /// Reading or writing failed.
    #[error("I/O error{}: {source}", if context.is_empty() { String::new() } else { format!(" ({context})") })]
    Io {
        /// What was being done, e.g. `writing CSV`; may be empty.
        context: String,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },

    /// A binary stream or recording is malformed at a byte offset.
    ///
    /// Display: `stream byte offset 1234: truncated frame: ...`.
    #[error("{what} byte offset {offset}: {message}")]
    Binary {
        /// `stream` or `recording`.
        what: &'static str,
        /// Offset (bytes from the start of the file) where the problem was found.
        offset: u64,
        /// What is wrong.
        message: String,
    },

    /// Any of the above, in a named file.
    ///
    /// Display: `scenarios/x.json: scenario field `name`: must not be empty`. The
    /// inner error is part of the message and deliberately not a `source()`, so an
    /// error report (anyhow's `Caused by:`) does not print it twice; see
    /// [`TypesError::inner`].
    #[error("{file}: {error}")]
    InFile {
        /// The file's path as given by the user.
        file: String,
        /// The error inside the file.
        error: Box<TypesError>,
    },

    /// An iceoryx2 call failed (creating a node, opening a service, creating a port).
    ///
    /// Display: ``iceoryx2: opening service `riskplan/a/state`: IncompatibleTypes``.
    #[error("iceoryx2: {context}: {message}")]
    Ipc {
        /// What was being done.
        context: String,
        /// iceoryx2's error, formatted with `{:?}`.
        message: String,
    },

    /// A riskplan service exists with message types of another layout: the process
    /// that created it (a planner or a client) was built with another riskplan wire
    /// version. iceoryx2 refuses to open it (`IncompatibleTypes`).
    ///
    /// Display: ``service `riskplan/a/points` was created with other message types
    /// (another riskplan wire version); this build speaks wire version 3 ...``.
    #[error(
        "service `{service}` was created with other message types than this build's \
         ({expected}): the process that created it (planner or client) speaks another \
         riskplan wire version; this build speaks wire version {version}. Run the \
         planner and its clients from the same riskplan release"
    )]
    IncompatibleWire {
        /// The service's name.
        service: String,
        /// This build's type name(s) of the service, e.g. `riskplan::LabeledPoint/2`.
        expected: String,
        /// This build's [`crate::wire::WIRE_VERSION`].
        version: u32,
    },
}

fn column_text(column: Option<usize>, name: &Option<String>) -> String {
    match (column, name) {
        (Some(c), Some(n)) => format!(", column {c} ({n})"),
        (Some(c), None) => format!(", column {c}"),
        _ => String::new(),
    }
}

impl TypesError {
    /// A [`TypesError::Field`] error.
    pub fn field(what: &'static str, path: impl Into<String>, message: impl Into<String>) -> Self {
        TypesError::Field {
            what,
            path: path.into(),
            message: message.into(),
        }
    }

    /// A [`TypesError::Csv`] error in one column.
    pub fn csv(line: usize, column: usize, name: &str, message: impl Into<String>) -> Self {
        TypesError::Csv {
            line,
            column: Some(column),
            column_name: Some(name.to_string()),
            message: message.into(),
        }
    }

    /// A [`TypesError::Csv`] error about a whole line.
    pub fn csv_line(line: usize, message: impl Into<String>) -> Self {
        TypesError::Csv {
            line,
            column: None,
            column_name: None,
            message: message.into(),
        }
    }

    /// An [`TypesError::Io`] error with context.
    pub fn io(context: impl Into<String>, source: std::io::Error) -> Self {
        TypesError::Io {
            context: context.into(),
            source,
        }
    }

    /// Wraps `self` with the name of the file it came from.
    pub fn in_file(self, file: impl AsRef<Path>) -> Self {
        TypesError::InFile {
            file: file.as_ref().display().to_string(),
            error: Box::new(self),
        }
    }

    /// The error without its [`TypesError::InFile`] wrappers (to match on its kind).
    pub fn inner(&self) -> &TypesError {
        match self {
            TypesError::InFile { error, .. } => error.inner(),
            other => other,
        }
    }
}

impl From<std::io::Error> for TypesError {
    fn from(source: std::io::Error) -> Self {
        TypesError::Io {
            context: String::new(),
            source,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_the_place() {
        let e = TypesError::field("scenario", "objects[3].shape.radius", "must be > 0, got -1");
        assert_eq!(
            e.to_string(),
            "scenario field `objects[3].shape.radius`: must be > 0, got -1"
        );
        let e = TypesError::csv(17, 2, "y", "not a number: \"abc\"");
        assert_eq!(
            e.to_string(),
            "CSV line 17, column 2 (y): not a number: \"abc\""
        );
        let e = TypesError::csv_line(3, "expected 3 columns, got 2").in_file("points.csv");
        assert_eq!(
            e.to_string(),
            "points.csv: CSV line 3: expected 3 columns, got 2"
        );
        assert!(std::error::Error::source(&e).is_none(), "not printed twice");
        assert!(matches!(e.inner(), TypesError::Csv { line: 3, .. }));
        let e = TypesError::io("writing CSV", std::io::Error::other("disk full"));
        assert_eq!(e.to_string(), "I/O error (writing CSV): disk full");
    }
}
