//! Small helpers over `roxmltree` that turn every problem into an [`ImportError`]
//! naming the element, the nearest enclosing id and the line.

use roxmltree::{Document, Node};

/// Errors of the CommonRoad import. Every message names the element, the id of the
/// nearest enclosing element that has one, and the line in the XML file.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    /// The file could not be read.
    #[error("reading {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// The file is not well-formed XML (roxmltree's message carries line and column).
    #[error("not well-formed XML: {0}")]
    Syntax(#[from] roxmltree::Error),
    /// An element is missing, malformed or unsupported.
    #[error("line {line}: <{element}>{owner}: {message}")]
    Element {
        line: u32,
        element: String,
        /// ` in <dynamicObstacle id="30">` (or empty).
        owner: String,
        message: String,
    },
    /// The imported scenario does not validate (should not happen for accepted input;
    /// kept as an error rather than a panic).
    #[error("imported scenario is invalid: {0}")]
    Scenario(#[from] riskplan_types::error::TypesError),
    /// A command-line option does not fit the file (e.g. an unknown planning problem).
    #[error("{0}")]
    Option(String),
}

/// Line (1-based) of a node.
pub fn line(doc: &Document, n: Node) -> u32 {
    doc.text_pos_at(n.range().start).row
}

/// An [`ImportError::Element`] at `n`.
pub fn err(doc: &Document, n: Node, message: impl Into<String>) -> ImportError {
    let owner = n
        .ancestors()
        .skip(1)
        .find(|a| a.is_element() && a.attribute("id").is_some())
        .map(|a| {
            format!(
                " in <{} id=\"{}\">",
                a.tag_name().name(),
                a.attribute("id").unwrap_or_default()
            )
        })
        .unwrap_or_default();
    let own_id = n
        .attribute("id")
        .map(|id| format!(" id=\"{id}\""))
        .unwrap_or_default();
    ImportError::Element {
        line: line(doc, n),
        element: format!("{}{own_id}", n.tag_name().name()),
        owner,
        message: message.into(),
    }
}

/// Element children of `n`.
pub fn elements<'a, 'i>(n: Node<'a, 'i>) -> impl Iterator<Item = Node<'a, 'i>> {
    n.children().filter(|c| c.is_element())
}

/// The first child element called `name`.
pub fn child<'a, 'i>(n: Node<'a, 'i>, name: &str) -> Option<Node<'a, 'i>> {
    elements(n).find(|c| c.tag_name().name() == name)
}

/// The first child element called `name`, or an error naming `n`.
pub fn req<'a, 'i>(
    doc: &Document,
    n: Node<'a, 'i>,
    name: &str,
) -> Result<Node<'a, 'i>, ImportError> {
    child(n, name).ok_or_else(|| err(doc, n, format!("missing <{name}>")))
}

/// The finite number in the text of `n`.
pub fn number(doc: &Document, n: Node) -> Result<f64, ImportError> {
    let text = n.text().unwrap_or("").trim();
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(err(doc, n, format!("not a finite number: \"{text}\""))),
    }
}

/// The number in child `name` of `n`.
pub fn num_child(doc: &Document, n: Node, name: &str) -> Result<f64, ImportError> {
    number(doc, req(doc, n, name)?)
}

/// A `<point><x/><y/></point>`.
pub fn point(doc: &Document, n: Node) -> Result<[f64; 2], ImportError> {
    Ok([num_child(doc, n, "x")?, num_child(doc, n, "y")?])
}

/// The value of a CommonRoad value element: `<exact>` or the midpoint of
/// `<intervalStart>`/`<intervalEnd>` (second item: whether it was an interval).
pub fn value(doc: &Document, n: Node) -> Result<(f64, bool), ImportError> {
    if let Some(e) = child(n, "exact") {
        return Ok((number(doc, e)?, false));
    }
    match (child(n, "intervalStart"), child(n, "intervalEnd")) {
        (Some(a), Some(b)) => {
            let (a, b) = (number(doc, a)?, number(doc, b)?);
            if a > b {
                return Err(err(doc, n, format!("interval [{a}, {b}] is empty")));
            }
            Ok((0.5 * (a + b), true))
        }
        _ => Err(err(
            doc,
            n,
            "expected <exact> or <intervalStart> and <intervalEnd>",
        )),
    }
}

/// The integer time step in a `<time>` element (an exact value, or an interval's start).
pub fn time_step(doc: &Document, n: Node) -> Result<i64, ImportError> {
    let v = match child(n, "exact") {
        Some(e) => number(doc, e)?,
        None => number(doc, req(doc, n, "intervalStart")?)?,
    };
    if v.fract() != 0.0 || v.abs() > 1e12 {
        return Err(err(
            doc,
            n,
            format!("time step must be an integer, got {v}"),
        ));
    }
    Ok(v as i64)
}
