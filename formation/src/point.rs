//! Points `[x, y]` read from a scenario exactly: an array of any other
//! length is refused. (Deserialising `[f64; 2]` directly takes the first
//! two numbers of a longer array and drops the rest without a word, so
//! `goal = [4.0, 0.0, 99.0]` would pass as `[4.0, 0.0]`.)

use serde::de::{Deserializer, Error, IgnoredAny, SeqAccess, Visitor};
use std::fmt;

struct Exact;

impl<'de> Visitor<'de> for Exact {
    type Value = [f64; 2];

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a point [x, y]: an array of exactly 2 numbers")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<[f64; 2], A::Error> {
        let x = seq
            .next_element()?
            .ok_or_else(|| A::Error::invalid_length(0, &self))?;
        let y = seq
            .next_element()?
            .ok_or_else(|| A::Error::invalid_length(1, &self))?;
        let mut n = 2;
        while seq.next_element::<IgnoredAny>()?.is_some() {
            n += 1;
        }
        if n > 2 {
            return Err(A::Error::invalid_length(n, &self));
        }
        Ok([x, y])
    }
}

/// A point, refusing arrays of another length.
pub fn exact<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 2], D::Error> {
    d.deserialize_seq(Exact)
}

struct Points;

impl<'de> Visitor<'de> for Points {
    type Value = Vec<[f64; 2]>;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("an array of points [x, y]")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<[f64; 2]>, A::Error> {
        let mut out = Vec::with_capacity(seq.size_hint().unwrap_or(0).min(1 << 16));
        while let Some(p) = seq.next_element::<Point>()? {
            out.push(p.0);
        }
        Ok(out)
    }
}

/// One element of a point list.
struct Point([f64; 2]);

impl<'de> serde::Deserialize<'de> for Point {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Point, D::Error> {
        exact(d).map(Point)
    }
}

/// A list of points, each of exactly 2 numbers.
pub fn exact_list<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<[f64; 2]>, D::Error> {
    d.deserialize_seq(Points)
}

/// An optional list of points (a field that may be absent).
pub fn exact_list_opt<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Vec<[f64; 2]>>, D::Error> {
    exact_list(d).map(Some)
}
