//! Reading the project's CSV files (trajectories, hand scripts, demonstrations): a header row
//! naming the columns, then one comma-separated record a line.
//!
//! Only what those files need: no quoting, `#` comment lines and blank lines skipped, every
//! number checked finite, every error naming its line.

use crate::Error;

/// A parsed CSV table with named columns.
#[derive(Debug, Clone)]
pub struct Table {
    header: Vec<String>,
    rows: Vec<(usize, Vec<String>)>,
}

impl Table {
    /// Parses `text`, requiring each column of `required` in the header.
    pub fn parse(text: &str, required: &[&str]) -> Result<Self, Error> {
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim()))
            .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
        let (_, header_line) = lines.next().ok_or_else(|| csv_error(1, "no header row"))?;
        let header: Vec<String> = header_line
            .split(',')
            .map(|c| c.trim().to_owned())
            .collect();
        for col in required {
            if !header.iter().any(|h| h == col) {
                return Err(csv_error(
                    1,
                    format!("header {header_line:?} lacks column {col:?}"),
                ));
            }
        }
        let mut rows = Vec::new();
        for (line, text) in lines {
            let fields: Vec<String> = text.split(',').map(|c| c.trim().to_owned()).collect();
            if fields.len() != header.len() {
                return Err(csv_error(
                    line,
                    format!("{} fields, the header has {}", fields.len(), header.len()),
                ));
            }
            rows.push((line, fields));
        }
        Ok(Self { header, rows })
    }

    /// Whether the header has column `name`.
    pub fn has(&self, name: &str) -> bool {
        self.column(name).is_some()
    }

    /// Number of records.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether there are no records.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    fn column(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|h| h == name)
    }

    /// The records, in file order.
    pub fn records(&self) -> impl Iterator<Item = Record<'_>> {
        self.rows.iter().map(move |(line, fields)| Record {
            table: self,
            line: *line,
            fields,
        })
    }
}

/// One record of a [`Table`].
#[derive(Debug, Clone, Copy)]
pub struct Record<'t> {
    table: &'t Table,
    line: usize,
    fields: &'t [String],
}

impl Record<'_> {
    /// Line number in the file, from 1.
    pub fn line(&self) -> usize {
        self.line
    }

    /// The text in column `name`.
    pub fn text(&self, name: &str) -> Result<&str, Error> {
        let col = self
            .table
            .column(name)
            .ok_or_else(|| csv_error(self.line, format!("no column {name:?}")))?;
        Ok(&self.fields[col])
    }

    /// The finite number in column `name`.
    pub fn number(&self, name: &str) -> Result<f64, Error> {
        let text = self.text(name)?;
        match text.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(_) => Err(csv_error(
                self.line,
                format!("{name} = {text} is not finite"),
            )),
            Err(_) => Err(csv_error(
                self.line,
                format!("{name} = {text:?} is not a number"),
            )),
        }
    }

    /// Columns `x`, `y`, `z` as a point.
    pub fn point(&self) -> Result<[f64; 3], Error> {
        Ok([self.number("x")?, self.number("y")?, self.number("z")?])
    }
}

fn csv_error(line: usize, reason: impl Into<String>) -> Error {
    Error::Csv {
        line,
        reason: reason.into(),
    }
}

/// Reads a timed trajectory `t,x,y,z`: at least two records, times strictly increasing.
pub fn trajectory(text: &str) -> Result<Vec<crate::msg::TimedPoint>, Error> {
    let table = Table::parse(text, &["t", "x", "y", "z"])?;
    let mut out: Vec<crate::msg::TimedPoint> = Vec::with_capacity(table.len());
    for r in table.records() {
        let t = r.number("t")?;
        if let Some(prev) = out.last()
            && t <= prev.t
        {
            return Err(csv_error(
                r.line(),
                format!("t = {t} does not increase (previous {})", prev.t),
            ));
        }
        out.push(crate::msg::TimedPoint { t, p: r.point()? });
    }
    if out.len() < 2 {
        return Err(csv_error(
            1,
            format!("{} samples, need at least 2", out.len()),
        ));
    }
    Ok(out)
}

/// Writes a timed trajectory as CSV `t,x,y,z`, which [`trajectory`] reads back exactly.
pub fn trajectory_csv(samples: &[crate::msg::TimedPoint]) -> String {
    let mut csv = String::from("t,x,y,z\n");
    for s in samples {
        let [x, y, z] = s.p.map(number);
        csv += &format!("{},{x},{y},{z}\n", number(s.t));
    }
    csv
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_a_trajectory() {
        let t = trajectory("# reach\nt,x,y,z\n0,1,2,3\n\n0.5,1,2,4\n").expect("valid");
        assert_eq!(t.len(), 2);
        assert_eq!(t[1].p, [1.0, 2.0, 4.0]);
        assert_eq!(trajectory(&trajectory_csv(&t)).expect("reads back"), t);
    }

    #[test]
    fn errors_name_the_line() {
        let err = |text: &str| match trajectory(text) {
            Err(Error::Csv { line, reason }) => (line, reason),
            other => panic!("expected a CSV error, got {other:?}"),
        };
        assert_eq!(err("t,x,y\n").0, 1);
        assert_eq!(err("t,x,y,z\n0,1,2,3\n1,nan,2,3\n").0, 3);
        assert_eq!(err("t,x,y,z\n0,1,2,3\n1,a,2,3\n").0, 3);
        assert_eq!(err("t,x,y,z\n0,1,2,3\n0,1,2,3\n").0, 3);
        assert_eq!(err("t,x,y,z\n0,1,2\n").0, 2);
        assert!(err("t,x,y,z\n0,1,2,3\n").1.contains("at least 2"));
    }
}

/// Formats a number for the project's CSV files: shortest round-trip form, in exponent
/// notation when it is tiny or huge, so a file stays readable and reads back exactly.
pub fn number(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-4..1e15).contains(&a) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

#[cfg(test)]
mod number_tests {
    use super::number;

    #[test]
    fn round_trips_and_stays_short() {
        for v in [0.0, 1.5, -0.25, 5.1e-47, 1e300, 0.1 + 0.2, -3.3e-5] {
            let s = number(v);
            assert_eq!(s.parse::<f64>().ok(), Some(v), "{s}");
            assert!(s.len() < 26, "{s}");
        }
    }
}
