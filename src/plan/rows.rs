//! Parallel work over the rows of CSR arrays: rows are cut into chunks of consecutive
//! rows, and each array is split at the chunks' boundaries into disjoint slices, so that
//! each chunk is written by one job without locks or per-row allocations.

use std::ops::Range;

/// Consecutive row ranges covering `0..n`, each of at most `rows` rows.
pub fn row_chunks(n: usize, rows: usize) -> Vec<Range<usize>> {
    (0..n)
        .step_by(rows.max(1))
        .map(|first| first..(first + rows).min(n))
        .collect()
}

/// Splits `data` into consecutive disjoint slices of the given lengths (whatever remains
/// after the last one is dropped).
pub fn split_lengths<T>(
    mut data: &mut [T],
    lengths: impl IntoIterator<Item = usize>,
) -> Vec<&mut [T]> {
    let mut out = Vec::new();
    for len in lengths {
        let (head, tail) = std::mem::take(&mut data).split_at_mut(len);
        out.push(head);
        data = tail;
    }
    out
}

/// Splits an array of CSR entries (`offsets[n]` long) into one slice per chunk.
pub fn split_entries<'a, T>(
    data: &'a mut [T],
    offsets: &[usize],
    chunks: &[Range<usize>],
) -> Vec<&'a mut [T]> {
    split_lengths(
        data,
        chunks.iter().map(|r| offsets[r.end] - offsets[r.start]),
    )
}

/// Splits an array with one element per row into one slice per chunk.
pub fn split_rows<'a, T>(data: &'a mut [T], chunks: &[Range<usize>]) -> Vec<&'a mut [T]> {
    split_lengths(data, chunks.iter().map(|r| r.len()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunks_cover_the_rows_and_slices_follow_the_offsets() {
        let chunks = row_chunks(7, 3);
        assert_eq!(chunks, vec![0..3, 3..6, 6..7]);
        let offsets = [0, 2, 2, 5, 6, 6, 9, 10];
        let mut entries: Vec<usize> = (0..10).collect();
        let parts = split_entries(&mut entries, &offsets, &chunks);
        let lens: Vec<usize> = parts.iter().map(|p| p.len()).collect();
        assert_eq!(lens, vec![5, 4, 1]);
        assert_eq!(parts[1][0], 5);
        let mut per_row = [0u8; 7];
        assert_eq!(split_rows(&mut per_row, &chunks)[2].len(), 1);
        assert!(row_chunks(0, 4).is_empty());
    }
}
