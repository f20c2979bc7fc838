//! Training data of the diffusion stage: token sequences with their captions.
//!
//! The diffusion crate knows nothing of motion: an item is a sequence of code ids and the captions that describe
//! it. [`TokenDataset::from_token_file`] reads what `m2dm tokenize` writes ([`m2dm_core::tokens`]); tests and toy
//! problems build one directly with [`TokenDataset::new`].

use m2dm_core::dataset::texts::Caption;
use m2dm_core::tokens::TokenFile;

use crate::Error;

/// One training item: a token sequence (codes only, no `[PAD]`) and the plain-text captions that describe it.
#[derive(Clone, Debug, PartialEq)]
pub struct TokenExample {
    /// Code ids, each `< K`.
    pub tokens: Vec<u32>,
    /// Captions (plain text, at least one).
    pub captions: Vec<String>,
}

/// Token sequences of one split, with the codebook size they come from.
#[derive(Clone, Debug, PartialEq)]
pub struct TokenDataset {
    num_codes: usize,
    items: Vec<TokenExample>,
}

impl TokenDataset {
    /// A dataset of `items` over a codebook of `num_codes` codes.
    ///
    /// # Errors
    ///
    /// [`Error::Data`] when there is no item, an item has no token or no caption, a caption is empty, or an id is
    /// not a code.
    pub fn new(num_codes: usize, items: Vec<TokenExample>) -> Result<Self, Error> {
        if num_codes == 0 {
            return Err(Error::NoCodes);
        }
        if items.is_empty() {
            return Err(Error::Data("the dataset has no item with tokens and a caption".into()));
        }
        for (i, item) in items.iter().enumerate() {
            if item.tokens.is_empty() {
                return Err(Error::Data(format!("item {i} has no token")));
            }
            if let Some(&bad) = item.tokens.iter().find(|&&t| t as usize >= num_codes) {
                return Err(Error::Data(format!("item {i}: token {bad} is outside the codebook of {num_codes}")));
            }
            if item.captions.is_empty() || item.captions.iter().any(|c| c.trim().is_empty()) {
                return Err(Error::Data(format!("item {i} has no caption or an empty one")));
            }
        }
        Ok(Self { num_codes, items })
    }

    /// The items of a token file. Items without a caption are left out (they cannot teach text conditioning);
    /// the second value counts them.
    ///
    /// # Errors
    ///
    /// [`Error::Data`] naming the item when a caption line does not parse, and what [`new`](Self::new) reports.
    pub fn from_token_file(file: &TokenFile) -> Result<(Self, usize), Error> {
        let mut items = Vec::with_capacity(file.items.len());
        let mut skipped = 0;
        for item in &file.items {
            let captions = item
                .captions
                .iter()
                .map(|line| Caption::parse(line).map(|c| c.text))
                .collect::<Result<Vec<_>, _>>()
                .map_err(|e| Error::Data(format!("split {}, item {}: bad caption: {e}", file.header.split, item.id)))?;
            let captions: Vec<String> = captions.into_iter().filter(|c| !c.trim().is_empty()).collect();
            if captions.is_empty() || item.tokens.is_empty() {
                skipped += 1;
                continue;
            }
            items.push(TokenExample { tokens: item.tokens.clone(), captions });
        }
        Ok((Self::new(file.header.codebook_size, items)?, skipped))
    }

    /// Codebook size `K`.
    pub fn num_codes(&self) -> usize {
        self.num_codes
    }

    /// The items.
    pub fn items(&self) -> &[TokenExample] {
        &self.items
    }

    /// Number of items.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether there is no item (never true for a constructed dataset).
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Every caption of every item, for building a vocabulary.
    pub fn captions(&self) -> impl Iterator<Item = &str> {
        self.items.iter().flat_map(|i| i.captions.iter().map(String::as_str))
    }

    /// The longest token sequence.
    pub fn max_len(&self) -> usize {
        self.items.iter().map(|i| i.tokens.len()).max().unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_items_are_rejected_with_their_index() {
        let ok = |tokens: Vec<u32>, caption: &str| TokenExample { tokens, captions: vec![caption.into()] };
        assert!(TokenDataset::new(4, vec![ok(vec![0, 3], "a walk")]).is_ok());
        let e = TokenDataset::new(4, vec![ok(vec![0], "a"), ok(vec![4], "b")]).unwrap_err().to_string();
        assert!(e.contains("item 1") && e.contains("token 4"), "{e}");
        let e = TokenDataset::new(4, vec![ok(vec![1], "  ")]).unwrap_err().to_string();
        assert!(e.contains("empty"), "{e}");
        assert!(TokenDataset::new(4, vec![ok(vec![], "a")]).is_err());
        assert!(TokenDataset::new(4, vec![]).is_err());
    }
}
