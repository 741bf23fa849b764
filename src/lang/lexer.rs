//! Tokens of the model language and the lexer that produces them (with byte spans).

use super::diag::{Diagnostic, Span};

/// What a token is.
#[derive(Debug, Clone, PartialEq)]
pub enum Tok {
    /// A name: family, parameter, function, unit or keyword.
    Ident(String),
    /// A numeric literal; `integer` tells whether it was written without a fraction/exponent.
    Number {
        /// Its value.
        value: f64,
        /// Written as an integer (usable as an index).
        integer: bool,
    },
    /// `(`
    LParen,
    /// `)`
    RParen,
    /// `[`
    LBracket,
    /// `]`
    RBracket,
    /// `,`
    Comma,
    /// `:`
    Colon,
    /// `;`
    Semi,
    /// `=`
    Eq,
    /// `+`
    Plus,
    /// `-`
    Minus,
    /// `*`
    Star,
    /// `/`
    Slash,
    /// `.`
    Dot,
    /// `..`
    DotDot,
    /// `..=`
    DotDotEq,
    /// `>=`
    Ge,
    /// `<=`
    Le,
    /// End of input.
    Eof,
}

impl Tok {
    /// How the token reads in a message.
    pub fn describe(&self) -> String {
        match self {
            Tok::Ident(s) => format!("`{s}`"),
            Tok::Number { .. } => "a number".into(),
            Tok::LParen => "`(`".into(),
            Tok::RParen => "`)`".into(),
            Tok::LBracket => "`[`".into(),
            Tok::RBracket => "`]`".into(),
            Tok::Comma => "`,`".into(),
            Tok::Colon => "`:`".into(),
            Tok::Semi => "`;`".into(),
            Tok::Eq => "`=`".into(),
            Tok::Plus => "`+`".into(),
            Tok::Minus => "`-`".into(),
            Tok::Star => "`*`".into(),
            Tok::Slash => "`/`".into(),
            Tok::Dot => "`.`".into(),
            Tok::DotDot => "`..`".into(),
            Tok::DotDotEq => "`..=`".into(),
            Tok::Ge => "`>=`".into(),
            Tok::Le => "`<=`".into(),
            Tok::Eof => "end of file".into(),
        }
    }
}

/// A token with its byte span.
#[derive(Debug, Clone, PartialEq)]
pub struct Token {
    /// The token.
    pub tok: Tok,
    /// Where it is.
    pub span: Span,
}

/// Split `src` into tokens; unknown characters become diagnostics and are skipped.
/// `#` starts a comment that runs to the end of the line.
pub fn lex(src: &str, diags: &mut Vec<Diagnostic>) -> Vec<Token> {
    let bytes = src.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let c = bytes[i];
        if c.is_ascii_whitespace() {
            i += 1;
            continue;
        }
        if c == b'#' {
            while i < bytes.len() && bytes[i] != b'\n' {
                i += 1;
            }
            continue;
        }
        let start = i;
        let single = |t: Tok| (t, 1usize);
        let (tok, len) = match c {
            b'(' => single(Tok::LParen),
            b')' => single(Tok::RParen),
            b'[' => single(Tok::LBracket),
            b']' => single(Tok::RBracket),
            b',' => single(Tok::Comma),
            b':' => single(Tok::Colon),
            b';' => single(Tok::Semi),
            b'=' => single(Tok::Eq),
            b'+' => single(Tok::Plus),
            b'-' => single(Tok::Minus),
            b'*' => single(Tok::Star),
            b'/' => single(Tok::Slash),
            b'>' if bytes.get(i + 1) == Some(&b'=') => (Tok::Ge, 2),
            b'<' if bytes.get(i + 1) == Some(&b'=') => (Tok::Le, 2),
            b'.' if bytes.get(i + 1) == Some(&b'.') => {
                if bytes.get(i + 2) == Some(&b'=') {
                    (Tok::DotDotEq, 3)
                } else {
                    (Tok::DotDot, 2)
                }
            }
            b'.' if !bytes.get(i + 1).is_some_and(|b| b.is_ascii_digit()) => single(Tok::Dot),
            b'0'..=b'9' | b'.' => {
                let mut j = i;
                let mut integer = true;
                while j < bytes.len() && bytes[j].is_ascii_digit() {
                    j += 1;
                }
                // A fraction, but not the start of a range `1..N`.
                if j < bytes.len() && bytes[j] == b'.' && bytes.get(j + 1) != Some(&b'.') {
                    integer = false;
                    j += 1;
                    while j < bytes.len() && bytes[j].is_ascii_digit() {
                        j += 1;
                    }
                }
                if j < bytes.len() && (bytes[j] == b'e' || bytes[j] == b'E') {
                    let mut k = j + 1;
                    if k < bytes.len() && (bytes[k] == b'+' || bytes[k] == b'-') {
                        k += 1;
                    }
                    if k < bytes.len() && bytes[k].is_ascii_digit() {
                        integer = false;
                        while k < bytes.len() && bytes[k].is_ascii_digit() {
                            k += 1;
                        }
                        j = k;
                    }
                }
                let text = &src[i..j];
                match text.parse::<f64>() {
                    Ok(value) if value.is_finite() => (Tok::Number { value, integer }, j - i),
                    Ok(_) => {
                        diags.push(
                            Diagnostic::new(
                                "olivar::lang::number",
                                format!("`{text}` is out of range (larger than any finite number)"),
                                Span::new(i, j - i),
                                "this literal",
                            )
                            .with_help("write a finite number, at most about 1.8e308"),
                        );
                        // Still a number, so that a unit after it is not a stray name.
                        (
                            Tok::Number {
                                value: 0.0,
                                integer,
                            },
                            j - i,
                        )
                    }
                    Err(_) => {
                        diags.push(
                            Diagnostic::new(
                                "olivar::lang::number",
                                format!("`{text}` is not a valid number"),
                                Span::new(i, j - i),
                                "this literal",
                            )
                            .with_help("write numbers like 4, 0.5 or 1e-3"),
                        );
                        i = j;
                        continue;
                    }
                }
            }
            c if c.is_ascii_alphabetic() || c == b'_' => {
                let mut j = i;
                while j < bytes.len() && (bytes[j].is_ascii_alphanumeric() || bytes[j] == b'_') {
                    j += 1;
                }
                (Tok::Ident(src[i..j].to_string()), j - i)
            }
            _ => {
                // Skip the whole (possibly multi-byte) character.
                let ch_len = src[i..].chars().next().map_or(1, char::len_utf8);
                let ch = &src[i..i + ch_len];
                diags.push(
                    Diagnostic::new(
                        "olivar::lang::character",
                        format!("unexpected character `{}`", ch.escape_debug()),
                        Span::new(i, ch_len),
                        "not part of the language",
                    )
                    .with_help("names use ASCII letters, digits and `_`; comments start with `#`"),
                );
                i += ch_len;
                continue;
            }
        };
        out.push(Token {
            tok,
            span: Span::new(start, len),
        });
        i += len;
    }
    out.push(Token {
        tok: Tok::Eof,
        span: Span::new(src.len(), 0),
    });
    out
}
