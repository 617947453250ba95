//! Recording order of trajectories: their ids, numbers compared by value.

use std::cmp::Ordering;

/// Indices of trajectory `ids` in id order (the recording order in the data sets here),
/// numbers inside ids compared by value (`a-9` before `a-10`) whatever their padding.
pub fn id_order<S: AsRef<str>>(ids: &[S]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..ids.len()).collect();
    order.sort_by(|&a, &b| natural_cmp(ids[a].as_ref(), ids[b].as_ref()));
    order
}

/// Compares strings chunk by chunk, runs of ASCII digits by numeric value.
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (mut a, mut b) = (a.as_bytes(), b.as_bytes());
    loop {
        match (a.first(), b.first()) {
            (None, None) => return Ordering::Equal,
            (None, Some(_)) => return Ordering::Less,
            (Some(_), None) => return Ordering::Greater,
            (Some(x), Some(y)) if x.is_ascii_digit() && y.is_ascii_digit() => {
                let da = a.iter().take_while(|c| c.is_ascii_digit()).count();
                let db = b.iter().take_while(|c| c.is_ascii_digit()).count();
                let (na, nb) = (trim_zeros(&a[..da]), trim_zeros(&b[..db]));
                let by_value = na.len().cmp(&nb.len()).then_with(|| na.cmp(nb));
                if by_value != Ordering::Equal {
                    return by_value;
                }
                a = &a[da..];
                b = &b[db..];
            }
            (Some(x), Some(y)) => {
                if x != y {
                    return x.cmp(y);
                }
                a = &a[1..];
                b = &b[1..];
            }
        }
    }
}

fn trim_zeros(digits: &[u8]) -> &[u8] {
    let zeros = digits.iter().take_while(|&&c| c == b'0').count();
    &digits[zeros..]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_order_by_the_value_of_their_numbers() {
        let mut ids = vec!["a-10", "a-9", "a-009b", "b-1", "a-011", "a-2"];
        ids.sort_by(|x, y| natural_cmp(x, y));
        assert_eq!(ids, vec!["a-2", "a-9", "a-009b", "a-10", "a-011", "b-1"]);
    }
}
