//! The `evaluate` example's `--episodes-csv` files as a header and rows of cells, with the errors
//! that name the file, the row and the column. What [`crate::aim`] and [`crate::gripper`] read
//! their episodes from. A leaf: it imports no other module.

type Result<T> = std::result::Result<T, String>;

/// One file's header and rows.
pub struct EpisodesCsv {
    path: String,
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl EpisodesCsv {
    pub fn read(path: &std::path::Path) -> Result<EpisodesCsv> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        let mut lines = text.lines();
        let split = |line: &str| line.split(',').map(str::to_string).collect::<Vec<_>>();
        let header = split(lines.next().ok_or_else(|| format!("{} is empty", path.display()))?);
        Ok(EpisodesCsv { path: path.display().to_string(), header, rows: lines.map(split).collect() })
    }

    /// The index of a column, if the file has it.
    pub fn column(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|c| c == name)
    }

    /// The index of a column the file must have.
    pub fn need(&self, name: &str) -> Result<usize> {
        self.column(name).ok_or_else(|| format!("{}: no column {name}", self.path))
    }

    pub fn rows(&self) -> usize {
        self.rows.len()
    }

    /// Row `i`'s cell in column `k`, trimmed; empty where the row is short.
    pub fn cell(&self, i: usize, k: usize) -> &str {
        self.rows[i].get(k).map_or("", |c| c.trim())
    }

    /// Row `i`'s cell in column `k` as a number.
    pub fn number(&self, i: usize, k: usize) -> Result<f64> {
        self.cell(i, k)
            .parse::<f64>()
            .map_err(|_| format!("{}: row {}: column {} is not a number", self.path, i + 1, self.header[k]))
    }

    /// Row `i`'s cell in column `k` as a step, `None` where it is empty.
    pub fn step(&self, i: usize, k: usize) -> Result<Option<usize>> {
        match self.cell(i, k) {
            "" => Ok(None),
            c => c
                .parse()
                .map(Some)
                .map_err(|_| format!("{}: row {}: column {} is not a step", self.path, i + 1, self.header[k])),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_are_numbers_steps_or_errors_that_say_where() {
        let p = std::env::temp_dir().join(format!("xtask-episodes-csv-{}.csv", std::process::id()));
        std::fs::write(&p, "success,first_success\n1,7\n0,\nx,y\n").unwrap();
        let csv = EpisodesCsv::read(&p).unwrap();
        let (s, f) = (csv.need("success").unwrap(), csv.column("first_success").unwrap());
        assert_eq!(csv.rows(), 3);
        assert_eq!((csv.number(0, s), csv.step(0, f), csv.step(1, f)), (Ok(1.0), Ok(Some(7)), Ok(None)));
        assert!(csv.number(2, s).unwrap_err().ends_with("row 3: column success is not a number"));
        assert!(csv.step(2, f).unwrap_err().ends_with("row 3: column first_success is not a step"));
        assert!(csv.need("desired_0").unwrap_err().ends_with("no column desired_0"));
        std::fs::write(&p, "").unwrap();
        assert!(EpisodesCsv::read(&p).err().unwrap().ends_with("is empty"));
        std::fs::remove_file(&p).unwrap();
    }
}
