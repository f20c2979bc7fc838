//! Value parsers of flags that clap's own do not cover.

/// A count of at least 1.
pub(crate) fn positive(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(e.to_string()),
    }
}

/// A span of frames, `START:END` (END exclusive).
pub(crate) fn span(s: &str) -> Result<m2dm_pipeline::Span, String> {
    let (start, end) = s.split_once(':').ok_or_else(|| format!("{s:?} is not START:END (frames, e.g. 40:80)"))?;
    let frame = |v: &str| v.trim().parse::<usize>().map_err(|e| format!("{v:?} in {s:?} is not a frame number: {e}"));
    Ok(m2dm_pipeline::Span { start: frame(start)?, end: frame(end)? })
}
