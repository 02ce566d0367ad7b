//! The TOML overlay every config layer of the workspace uses: a deep merge of one table over
//! another, and parser messages on one line.

/// Deep-merges `over` into `base`: tables merge key by key, everything else is replaced.
pub fn merge_toml(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_toml(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// A parser message on one line (toml's messages quote the source over several lines).
pub fn one_line(message: &str) -> String {
    message
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nested_tables_merge_and_leaves_are_replaced() {
        let mut base: toml::Table = "a = 1\n[t]\nx = 1\ny = 2\n[t.u]\nz = 3".parse().unwrap();
        let over: toml::Table = "b = 2\n[t]\ny = 5\n[t.u]\nw = 4".parse().unwrap();
        merge_toml(&mut base, over);
        let want: toml::Table = "a = 1\nb = 2\n[t]\nx = 1\ny = 5\n[t.u]\nz = 3\nw = 4"
            .parse()
            .unwrap();
        assert_eq!(base, want);
        // A table over a leaf replaces the leaf (and vice versa).
        let mut base: toml::Table = "a = 1".parse().unwrap();
        merge_toml(&mut base, "[a]\nk = 1".parse().unwrap());
        assert_eq!(base, "[a]\nk = 1".parse::<toml::Table>().unwrap());
    }

    #[test]
    fn messages_fold_onto_one_line() {
        assert_eq!(
            one_line("  TOML parse error\n\n  | x = \n  ^\n"),
            "TOML parse error | x = ^"
        );
    }
}
