//! The `KEY=VALUE,…` lists options are written in (the physics, drawn ranges, plant changes, a
//! fault's parameters): one splitter, which refuses an item without `=` and a key given twice;
//! each caller names what is wrong in its own option's words.

/// What is wrong with one item of a list.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bad<'a> {
    /// The item has no `=`.
    NotPair(&'a str),
    /// The key was given before.
    Twice(&'a str),
}

/// The items of `list` — comma-separated, empty items skipped, items, keys and values trimmed
/// — as (key, value) in order; an item that is not KEY=VALUE, or a key given twice, comes as
/// what is wrong with it.
pub fn pairs(list: &str) -> impl Iterator<Item = Result<(&str, &str), Bad<'_>>> {
    let mut seen: Vec<&str> = Vec::new();
    list.split(',')
        .map(str::trim)
        .filter(|i| !i.is_empty())
        .map(move |item| {
            let (key, value) = item.split_once('=').ok_or(Bad::NotPair(item))?;
            let key = key.trim();
            if seen.contains(&key) {
                return Err(Bad::Twice(key));
            }
            seen.push(key);
            Ok((key, value.trim()))
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn it_splits_trims_and_refuses_what_is_no_pair_or_twice() {
        let got: Vec<_> = pairs(" a = 1 ,, b=x ").collect();
        assert_eq!(got, vec![Ok(("a", "1")), Ok(("b", "x"))]);
        assert_eq!(pairs("a=1,b").nth(1), Some(Err(Bad::NotPair("b"))));
        assert_eq!(pairs("a=1, a =2").nth(1), Some(Err(Bad::Twice("a"))));
        assert_eq!(pairs("").count(), 0);
    }
}
