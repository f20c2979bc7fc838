//! A reader for one kind of pickle: a `{str: int}` dict (GloVe's `our_vab_idx.pkl`), protocols 2 to 5.
//!
//! burn-store's pickle reader, used for `finest.tar`, stops at protocol 4's `FRAME` opcode, which
//! `pickle.dump` writes by default since Python 3.8; this one reads the few opcodes such a dict is made of.

/// The `(word, row)` pairs of a pickled `{str: int}` dict, in file order; the error says what is wrong.
pub fn read_str_int_dict(bytes: &[u8]) -> Result<Vec<(String, i64)>, String> {
    #[derive(Clone)]
    enum V {
        Mark,
        Str(String),
        Int(i64),
        Dict(Vec<(String, i64)>),
    }
    let mut stack: Vec<V> = Vec::new();
    let mut memo: std::collections::HashMap<u32, V> = std::collections::HashMap::new();
    let mut at = 0usize;
    let take = |at: &mut usize, n: usize| -> Result<&[u8], String> {
        let s = bytes.get(*at..*at + n).ok_or_else(|| format!("truncated at byte {}", *at))?;
        *at += n;
        Ok(s)
    };
    let le = |s: &[u8]| s.iter().rev().fold(0u64, |acc, &b| (acc << 8) | u64::from(b));
    let string = |s: &[u8]| String::from_utf8(s.to_vec()).map_err(|_| "a key is not UTF-8".to_owned());
    let set_items = |stack: &mut Vec<V>, pairs: Vec<V>| -> Result<(), String> {
        let Some(V::Dict(dict)) = stack.last_mut() else { return Err("SETITEM(S) without a dict".into()) };
        for kv in pairs.chunks(2) {
            match kv {
                [V::Str(k), V::Int(v)] => dict.push((k.clone(), *v)),
                _ => return Err("an entry is not a str key with an int value".into()),
            }
        }
        Ok(())
    };
    loop {
        let op = *take(&mut at, 1)?.first().ok_or("empty")?;
        match op {
            0x80 => {
                let proto = take(&mut at, 1)?[0];
                if !(2..=5).contains(&proto) {
                    return Err(format!("pickle protocol {proto}; 2 to 5 are supported"));
                }
            }
            0x95 => {
                take(&mut at, 8)?; // FRAME: its length; the frame's opcodes follow inline.
            }
            b'}' => stack.push(V::Dict(Vec::new())),
            b'(' => stack.push(V::Mark),
            0x94 => {
                let v = stack.last().cloned().ok_or("MEMOIZE on an empty stack")?;
                memo.insert(memo.len() as u32, v);
            }
            b'q' => {
                let i = u32::from(take(&mut at, 1)?[0]);
                memo.insert(i, stack.last().cloned().ok_or("BINPUT on an empty stack")?);
            }
            b'r' => {
                let i = le(take(&mut at, 4)?) as u32;
                memo.insert(i, stack.last().cloned().ok_or("LONG_BINPUT on an empty stack")?);
            }
            b'h' | b'j' => {
                let i = if op == b'h' { u32::from(take(&mut at, 1)?[0]) } else { le(take(&mut at, 4)?) as u32 };
                stack.push(memo.get(&i).cloned().ok_or_else(|| format!("memo {i} is not set"))?);
            }
            0x8c => {
                let n = usize::from(take(&mut at, 1)?[0]);
                stack.push(V::Str(string(take(&mut at, n)?)?));
            }
            b'X' => {
                let n = le(take(&mut at, 4)?) as usize;
                stack.push(V::Str(string(take(&mut at, n)?)?));
            }
            0x8d => {
                let n = le(take(&mut at, 8)?) as usize;
                stack.push(V::Str(string(take(&mut at, n)?)?));
            }
            b'K' => stack.push(V::Int(i64::from(take(&mut at, 1)?[0]))),
            b'M' => stack.push(V::Int(le(take(&mut at, 2)?) as i64)),
            b'J' => stack.push(V::Int(i64::from(le(take(&mut at, 4)?) as u32 as i32))),
            0x8a => {
                let n = usize::from(take(&mut at, 1)?[0]);
                if n > 8 {
                    return Err("an integer of more than 8 bytes".into());
                }
                let raw = take(&mut at, n)?;
                let mut v = le(raw) as i64;
                if n > 0 && n < 8 && raw[n - 1] & 0x80 != 0 {
                    v -= 1i64 << (8 * n);
                }
                stack.push(V::Int(v));
            }
            b's' => {
                let v = stack.pop().ok_or("SETITEM on an empty stack")?;
                let k = stack.pop().ok_or("SETITEM on an empty stack")?;
                set_items(&mut stack, vec![k, v])?;
            }
            b'u' => {
                let mark = stack.iter().rposition(|v| matches!(v, V::Mark)).ok_or("SETITEMS without a MARK")?;
                let pairs = stack.split_off(mark + 1);
                stack.pop();
                set_items(&mut stack, pairs)?;
            }
            b'.' => {
                return match stack.pop() {
                    Some(V::Dict(d)) => Ok(d),
                    _ => Err("the pickle is not a dict".into()),
                };
            }
            other => return Err(format!("unsupported pickle opcode 0x{other:02x} at byte {}", at - 1)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_protocol_2_and_4_dicts() {
        // python3 -c "import pickle; print(pickle.dumps({'sos': 0, 'walk': 300, 'unk': -2, 'x': 70000}, protocol=P))"
        let p2 = b"\x80\x02}q\x00(X\x03\x00\x00\x00sosq\x01K\x00X\x04\x00\x00\x00walkq\x02M,\x01X\x03\x00\x00\x00unkq\x03J\xfe\xff\xff\xffX\x01\x00\x00\x00xq\x04Jp\x11\x01\x00u.";
        let p4 = b"\x80\x04\x95+\x00\x00\x00\x00\x00\x00\x00}\x94(\x8c\x03sos\x94K\x00\x8c\x04walk\x94M,\x01\x8c\x03unk\x94J\xfe\xff\xff\xff\x8c\x01x\x94Jp\x11\x01\x00u.";
        let want: Vec<(String, i64)> =
            vec![("sos".into(), 0), ("walk".into(), 300), ("unk".into(), -2), ("x".into(), 70000)];
        assert_eq!(read_str_int_dict(p2).unwrap(), want);
        assert_eq!(read_str_int_dict(p4).unwrap(), want);
        assert!(read_str_int_dict(b"\x80\x04K\x01.").unwrap_err().contains("not a dict"));
        assert!(read_str_int_dict(b"\x80\x04}(").unwrap_err().contains("truncated"));
        assert!(read_str_int_dict(b"\x80\x04]").unwrap_err().contains("0x5d"));
    }
}
