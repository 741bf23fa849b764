//! Diagnostics of the model language: a message, a code, labelled source spans and help text,
//! rendered by miette (the CLI renders them; the library never prints).

use std::fmt;
use std::sync::Arc;

use miette::{GraphicalReportHandler, GraphicalTheme, LabeledSpan, NamedSource, SourceSpan};

/// A byte range in a model file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Span {
    /// Byte offset of the first byte.
    pub offset: usize,
    /// Length in bytes.
    pub len: usize,
}

impl Span {
    /// A span of `len` bytes at `offset`.
    pub fn new(offset: usize, len: usize) -> Self {
        Self { offset, len }
    }

    /// The smallest span covering both.
    pub fn join(self, other: Span) -> Span {
        let start = self.offset.min(other.offset);
        let end = (self.offset + self.len).max(other.offset + other.len);
        Span::new(start, end - start)
    }
}

impl From<Span> for SourceSpan {
    fn from(s: Span) -> Self {
        SourceSpan::from((s.offset, s.len))
    }
}

/// One problem found in a model file (or in its data), with where and why.
#[derive(Debug, Clone)]
pub struct Diagnostic {
    code: &'static str,
    message: String,
    labels: Vec<(Span, String)>,
    help: Option<String>,
    source: Option<NamedSource<Arc<str>>>,
}

impl Diagnostic {
    /// A diagnostic with a code (e.g. `olivar::lang::syntax`), a message and its primary label.
    pub fn new(
        code: &'static str,
        message: impl Into<String>,
        span: Span,
        label: impl Into<String>,
    ) -> Self {
        Self {
            code,
            message: message.into(),
            labels: vec![(span, label.into())],
            help: None,
            source: None,
        }
    }

    /// Add help text.
    pub fn with_help(mut self, help: impl Into<String>) -> Self {
        self.help = Some(help.into());
        self
    }

    /// Add a secondary label.
    pub fn with_label(mut self, span: Span, label: impl Into<String>) -> Self {
        self.labels.push((span, label.into()));
        self
    }

    /// Attach the source text (file name and contents) the spans refer to.
    pub fn with_source(mut self, source: &Source) -> Self {
        self.source = Some(NamedSource::new(source.name.clone(), source.text.clone()));
        self
    }

    /// The diagnostic's code.
    pub fn code_str(&self) -> &'static str {
        self.code
    }

    /// The message.
    pub fn message(&self) -> &str {
        &self.message
    }

    /// The primary span.
    pub fn span(&self) -> Span {
        self.labels.first().map(|l| l.0).unwrap_or_default()
    }

    /// The help text.
    pub fn help_text(&self) -> Option<&str> {
        self.help.as_deref()
    }
}

impl fmt::Display for Diagnostic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Diagnostic {}

impl miette::Diagnostic for Diagnostic {
    fn code<'a>(&'a self) -> Option<Box<dyn fmt::Display + 'a>> {
        Some(Box::new(self.code))
    }

    fn help<'a>(&'a self) -> Option<Box<dyn fmt::Display + 'a>> {
        self.help
            .as_ref()
            .map(|h| Box::new(h.clone()) as Box<dyn fmt::Display>)
    }

    fn source_code(&self) -> Option<&dyn miette::SourceCode> {
        self.source.as_ref().map(|s| s as &dyn miette::SourceCode)
    }

    fn labels(&self) -> Option<Box<dyn Iterator<Item = LabeledSpan> + '_>> {
        Some(Box::new(self.labels.iter().enumerate().map(
            |(k, (s, l))| {
                if k == 0 {
                    LabeledSpan::new_primary_with_span(Some(l.clone()), *s)
                } else {
                    LabeledSpan::new_with_span(Some(l.clone()), *s)
                }
            },
        )))
    }
}

/// A model file's name and text, shared by its diagnostics.
#[derive(Debug, Clone)]
pub struct Source {
    /// File name shown in diagnostics.
    pub name: String,
    /// The text.
    pub text: Arc<str>,
}

impl Source {
    /// A source from a name and its text.
    pub fn new(name: impl Into<String>, text: impl Into<Arc<str>>) -> Self {
        Self {
            name: name.into(),
            text: text.into(),
        }
    }

    /// 1-based line and column of a byte offset.
    pub fn line_col(&self, offset: usize) -> (usize, usize) {
        let before = &self.text[..offset.min(self.text.len())];
        let line = before.matches('\n').count() + 1;
        let col = before
            .rfind('\n')
            .map_or(before.len(), |p| before.len() - p - 1)
            + 1;
        (line, col)
    }
}

/// Render diagnostics as plain ASCII text (no colour), one after another, in source order.
/// This is the stable form used by the golden tests; the CLI may use a fancier theme.
pub fn render_plain(diags: &[Diagnostic]) -> String {
    render_with(diags, GraphicalTheme::none())
}

/// Most diagnostics [`render_with`] renders; the rest are counted in one closing line
/// (rendering one locates its line in the source, so rendering 10^5 would be quadratic, and
/// nobody reads past the first screens).
pub const MAX_RENDERED: usize = 50;

/// Render diagnostics with a miette theme: the first [`MAX_RENDERED`], then a line counting
/// the others.
pub fn render_with(diags: &[Diagnostic], theme: GraphicalTheme) -> String {
    let handler = GraphicalReportHandler::new_themed(theme)
        .with_width(100)
        .with_links(false);
    let mut out = String::new();
    for d in diags.iter().take(MAX_RENDERED) {
        let mut one = String::new();
        if handler.render_report(&mut one, d).is_err() {
            one = format!("{}\n", d.message);
        }
        out.push_str(&one);
    }
    if let Some(rest) = diags.len().checked_sub(MAX_RENDERED).filter(|&r| r > 0) {
        out.push_str(&format!(
            "... and {rest} more error{} not shown ({} in all; fix the first ones and check again)\n",
            if rest == 1 { "" } else { "s" },
            diags.len()
        ));
    }
    out
}
