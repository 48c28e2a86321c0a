//! Numbers in generated TOML that read as they were written.
//!
//! A serialiser that widens an `f32` to `f64` prints 0.3 as `0.30000001192092896`. In a config or
//! style file meant for people, [`tidy_f32_literals`] rewrites each such literal as the shortest
//! decimal of the `f32` it came from (`0.3`), which reads back as the same `f32`.

/// `x` as the `f64` nearest to the shortest decimal of `x as f32`, when `x` is exactly an `f32`
/// widened; any other value (a genuine `f64` such as 0.1) unchanged.
pub fn tidy_f32(x: f64) -> f64 {
    let single = x as f32;
    if !x.is_finite() || single as f64 != x {
        return x;
    }
    single.to_string().parse().unwrap_or(x)
}

/// `text` with every floating-point literal outside strings and comments passed through
/// [`tidy_f32`]. Integers, strings (`"0.30000001192092896"` stays) and comments are left as they
/// are.
pub fn tidy_f32_literals(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(c) = rest.chars().next() {
        let len = match c {
            '"' | '\'' => quoted_len(rest, c),
            '#' => rest.find('\n').unwrap_or(rest.len()),
            c if c.is_ascii_digit() || c == '-' || c == '+' || c == '.' => {
                let n = rest
                    .find(|ch: char| !(ch.is_ascii_alphanumeric() || "+-._".contains(ch)))
                    .unwrap_or(rest.len());
                out.push_str(&tidy_literal(&rest[..n]));
                rest = &rest[n..];
                continue;
            }
            c if c.is_alphanumeric() || c == '_' => rest
                .find(|ch: char| !(ch.is_alphanumeric() || ch == '_' || ch == '-'))
                .unwrap_or(rest.len()),
            c => c.len_utf8(),
        };
        out.push_str(&rest[..len]);
        rest = &rest[len..];
    }
    out
}

/// Length of the quoted string at the start of `s` (with its quotes; `\` escapes in `"` strings).
fn quoted_len(s: &str, quote: char) -> usize {
    let mut escaped = false;
    for (i, ch) in s.char_indices().skip(1) {
        match ch {
            '\\' if quote == '"' && !escaped => escaped = true,
            ch if ch == quote && !escaped => return i + 1,
            _ => escaped = false,
        }
    }
    s.len()
}

fn tidy_literal(token: &str) -> String {
    let is_float = token.contains(['.', 'e', 'E']) && !token.contains('_');
    match token.parse::<f64>() {
        Ok(x) if is_float => {
            let t = tidy_f32(x);
            if t == x {
                return token.to_string(); // no widened f32, or already as short as it gets
            }
            // a finite f64 displays without an exponent; keep a float a float in TOML: `2.0`, not `2`
            let s = t.to_string();
            if s.contains('.') {
                s
            } else {
                format!("{s}.0")
            }
        }
        _ => token.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn widened_f32_values_read_as_written_and_f64_values_are_kept() {
        assert_eq!(tidy_f32(0.3f32 as f64), 0.3);
        assert_eq!(tidy_f32(1e-4f32 as f64), 1e-4);
        assert_eq!(tidy_f32(0.1), 0.1);
        // an f64 that is no widened f32 keeps every digit
        assert_eq!(tidy_f32(0.30000000000000004), 0.30000000000000004);
        assert!(tidy_f32(f64::NAN).is_nan());
    }

    #[test]
    fn literals_outside_strings_and_comments_are_tidied() {
        let text = "lr = 0.0003000000142492354\n\
                    weight_decay = 0.00009999999747378752\n\
                    horizon = [0.20000000298023224, 0.6499999761581421]\n\
                    jpeg_quality = [35, 90]\n\
                    min = -0.30000001192092896\n\
                    gain = 2.0\n\
                    name = \"0.30000001192092896\"\n\
                    # 0.30000001192092896 in a comment\n\
                    seed = 44\n";
        let want = "lr = 0.0003\n\
                    weight_decay = 0.0001\n\
                    horizon = [0.2, 0.65]\n\
                    jpeg_quality = [35, 90]\n\
                    min = -0.3\n\
                    gain = 2.0\n\
                    name = \"0.30000001192092896\"\n\
                    # 0.30000001192092896 in a comment\n\
                    seed = 44\n";
        assert_eq!(tidy_f32_literals(text), want);
    }

    #[test]
    fn the_tidied_text_reads_back_as_the_same_f32_values() {
        let values = [0.7f32, 0.99, 1.6, 1e-5, 3e-4, 0.0, -2.5, 123456.79];
        for v in values {
            let text = format!("x = {}", v as f64);
            let tidied = tidy_f32_literals(&text);
            let back: f64 = tidied.trim_start_matches("x = ").parse().unwrap();
            assert_eq!(back as f32, v, "{text} -> {tidied}");
        }
    }
}
