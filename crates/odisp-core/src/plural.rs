//! Counts in words, singular or plural as the number needs: `1 thread`, `2 threads`.

/// `n` and the noun: `one` for exactly one, `many` otherwise (`0 objects`, `1 object`).
pub fn count(n: usize, one: &str, many: &str) -> String {
    format!("{n} {}", if n == 1 { one } else { many })
}

/// [`count`] for nouns whose plural adds an `s`.
pub fn count_s(n: usize, noun: &str) -> String {
    if n == 1 {
        format!("1 {noun}")
    } else {
        format!("{n} {noun}s")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_is_singular_and_every_other_count_plural() {
        assert_eq!(count_s(1, "thread"), "1 thread");
        assert_eq!(count_s(2, "thread"), "2 threads");
        assert_eq!(count_s(0, "object"), "0 objects");
        assert_eq!(count(1, "class", "classes"), "1 class");
        assert_eq!(count(3, "class", "classes"), "3 classes");
    }
}
