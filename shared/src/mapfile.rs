//! The text format of a saved map.
//!
//! ```text
//! ddr-map v1 8x4
//! 00000000
//! 00x00000
//! 00x00000
//! 00000000
//! ```
//!
//! The header names the format, its version and the size; then one line per row, top row
//! first, one letter per tile (`0`, `1`, `t`, `p`, `x`). A saved map holds only `0` and `x`,
//! but every tile letter parses, so a live map can be written and read the same way. Line
//! ends may be `\n` or `\r\n`; blank lines may follow the last row.

use crate::map::{SizeError, Tile, TileMap};
use std::fmt;

/// The first word of every map file.
pub const MAGIC: &str = "ddr-map";
/// The version this code writes and reads.
pub const VERSION: &str = "v1";

/// Why a map file does not parse, and where: `line` and `column` count from 1.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("line {line}, column {column}: {kind}")]
pub struct ParseError {
    pub line: usize,
    pub column: usize,
    pub kind: ParseErrorKind,
}

#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ParseErrorKind {
    #[error("the file is empty")]
    Empty,
    #[error("not a map file: it should start with `{MAGIC} {VERSION} WIDTHxHEIGHT`")]
    NotAMap,
    #[error("map version {0:?} is not supported (this program reads {VERSION})")]
    UnsupportedVersion(String),
    #[error("{0:?} is not a size like 8x8")]
    BadSize(String),
    #[error(transparent)]
    Size(#[from] SizeError),
    #[error("{0:?} is not a tile (0, 1, t, p, x)")]
    BadTile(char),
    #[error("the row has {found} tiles, the header says {expected}")]
    RowLength { expected: usize, found: usize },
    #[error("the file has {found} rows, the header says {expected}")]
    MissingRows { expected: usize, found: usize },
    #[error("text after the last row")]
    ExtraRows,
}

fn error(line: usize, column: usize, kind: ParseErrorKind) -> ParseError {
    ParseError { line, column, kind }
}

/// The lines of a text grid, numbered from 1, with `\r` line ends stripped and the blank lines
/// at the end dropped.
pub(crate) fn numbered_lines(text: &str) -> Vec<(usize, &str)> {
    let mut lines: Vec<(usize, &str)> = text
        .split('\n')
        .enumerate()
        .map(|(i, l)| (i + 1, l.strip_suffix('\r').unwrap_or(l)))
        .collect();
    while lines.last().is_some_and(|(_, l)| l.trim().is_empty()) {
        lines.pop();
    }
    lines
}

/// Parses a map file.
pub fn parse(text: &str) -> Result<TileMap, ParseError> {
    let lines = numbered_lines(text);
    let Some(&(_, header)) = lines.first() else {
        return Err(error(1, 1, ParseErrorKind::Empty));
    };
    let (width, height) = parse_header(header)?;
    let mut map = TileMap::new(width, height).map_err(|e| error(1, 1, e.into()))?;
    let rows = &lines[1..];
    for (y, &(line, text)) in rows.iter().enumerate() {
        if y == height {
            return Err(error(line, 1, ParseErrorKind::ExtraRows));
        }
        let mut found = 0;
        for (x, c) in text.chars().enumerate() {
            let tile = Tile::from_letter(c)
                .ok_or_else(|| error(line, x + 1, ParseErrorKind::BadTile(c)))?;
            if x < width {
                map.set(crate::Pos::new(x as u16, y as u16), tile);
            }
            found += 1;
        }
        if found != width {
            let column = found.min(width) + 1;
            return Err(error(
                line,
                column,
                ParseErrorKind::RowLength {
                    expected: width,
                    found,
                },
            ));
        }
    }
    if rows.len() < height {
        let line = lines.last().map_or(1, |&(l, _)| l + 1);
        return Err(error(
            line,
            1,
            ParseErrorKind::MissingRows {
                expected: height,
                found: rows.len(),
            },
        ));
    }
    Ok(map)
}

/// Reads `ddr-map v1 WxH`, reporting the column of the first word that is wrong.
fn parse_header(header: &str) -> Result<(usize, usize), ParseError> {
    let mut words = Vec::new();
    let mut column = 1;
    for piece in header.split(' ') {
        if !piece.is_empty() {
            words.push((column, piece));
        }
        column += piece.chars().count() + 1;
    }
    match words.as_slice() {
        [(_, MAGIC), (vc, version), rest @ ..] => {
            if *version != VERSION {
                return Err(error(
                    1,
                    *vc,
                    ParseErrorKind::UnsupportedVersion((*version).to_owned()),
                ));
            }
            let [(sc, size)] = rest else {
                let sc = rest.first().map_or(header.chars().count() + 1, |&(c, _)| c);
                let text = rest.iter().map(|(_, w)| *w).collect::<Vec<_>>().join(" ");
                return Err(error(1, sc, ParseErrorKind::BadSize(text)));
            };
            let bad = || error(1, *sc, ParseErrorKind::BadSize((*size).to_owned()));
            let (w, h) = size.split_once('x').ok_or_else(bad)?;
            let side = |s: &str| {
                if s.is_empty() || s.len() > 6 || !s.bytes().all(|b| b.is_ascii_digit()) {
                    None
                } else {
                    s.parse::<usize>().ok()
                }
            };
            Ok((side(w).ok_or_else(bad)?, side(h).ok_or_else(bad)?))
        }
        _ => Err(error(1, 1, ParseErrorKind::NotAMap)),
    }
}

/// Writes a map in the file format, ending with a newline.
pub fn render(map: &TileMap) -> String {
    let mut out = String::with_capacity(map.len() + usize::from(map.height()) + 24);
    out.push_str(&Header(map).to_string());
    for row in map.rows() {
        out.push_str(&row);
        out.push('\n');
    }
    out
}

struct Header<'a>(&'a TileMap);

impl fmt::Display for Header<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{MAGIC} {VERSION} {}x{}",
            self.0.width(),
            self.0.height()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Pos;

    #[test]
    fn round_trip() {
        let mut map = TileMap::new(4, 2).unwrap();
        map.set(Pos::new(2, 1), Tile::Obstacle);
        let text = render(&map);
        assert_eq!(text, "ddr-map v1 4x2\n0000\n00x0\n");
        assert_eq!(parse(&text).unwrap(), map);
        assert_eq!(parse(&text.replace('\n', "\r\n")).unwrap(), map);
        assert_eq!(parse(&format!("{text}\n\n")).unwrap(), map);
    }

    fn kind_at(text: &str) -> (usize, usize, ParseErrorKind) {
        let e = parse(text).unwrap_err();
        (e.line, e.column, e.kind)
    }

    #[test]
    fn errors_point_at_the_fault() {
        use ParseErrorKind::*;
        assert_eq!(kind_at(""), (1, 1, Empty));
        assert_eq!(kind_at("hello\n0"), (1, 1, NotAMap));
        assert_eq!(
            kind_at("ddr-map v2 1x1\n0"),
            (1, 9, UnsupportedVersion("v2".into()))
        );
        assert_eq!(
            kind_at("ddr-map v1 3by3\n000"),
            (1, 12, BadSize("3by3".into()))
        );
        assert_eq!(kind_at("ddr-map v1\n000"), (1, 11, BadSize("".into())));
        assert!(matches!(kind_at("ddr-map v1 0x3\n"), (1, 1, Size(_))));
        assert!(matches!(kind_at("ddr-map v1 300x3\n"), (1, 1, Size(_))));
        assert_eq!(kind_at("ddr-map v1 3x2\n000\n0q0\n"), (3, 2, BadTile('q')));
        assert_eq!(
            kind_at("ddr-map v1 3x2\n000\n00\n"),
            (
                3,
                3,
                RowLength {
                    expected: 3,
                    found: 2
                }
            )
        );
        assert_eq!(
            kind_at("ddr-map v1 3x2\n000\n0000\n"),
            (
                3,
                4,
                RowLength {
                    expected: 3,
                    found: 4
                }
            )
        );
        assert_eq!(
            kind_at("ddr-map v1 3x2\n000\n"),
            (
                3,
                1,
                MissingRows {
                    expected: 2,
                    found: 1
                }
            )
        );
        assert_eq!(kind_at("ddr-map v1 1x1\n0\n0\n"), (3, 1, ExtraRows));
        assert_eq!(
            kind_at("ddr-map v1 99999999999999999999x1\n"),
            (1, 12, BadSize("99999999999999999999x1".into()))
        );
    }
}
