//! Safetensors bytes that depend only on their contents.
//!
//! `safetensors::serialize` takes its `__metadata__` table as a `HashMap` and writes it in the
//! map's iteration order, which is seeded per map: the same checkpoint, written twice, gives
//! files with the same tensors and the same parsed header but different bytes. Every file
//! resdock writes in this format (demonstrations, diffusion-policy checkpoints and training
//! states, PPO checkpoints) goes through [`serialize_safetensors`] instead, which writes the
//! metadata keys in sorted order, so the same seed gives the same file to the byte.

use std::collections::BTreeMap;

use safetensors::tensor::View;
use safetensors::SafeTensorError;

/// The size of the header-length prefix, and the alignment of the header, in bytes.
const N_LEN: usize = 8;

/// Serialises `tensors` with `metadata` as safetensors bytes, the metadata keys in sorted
/// order.
///
/// The layout is the one `safetensors::serialize` writes: the little-endian header length, the
/// JSON header (the `__metadata__` table first, then the tensors in data order) padded with
/// spaces to a multiple of 8 bytes, then the tensor data. An empty `metadata` writes no
/// `__metadata__` table, as `safetensors::serialize(tensors, None)` does.
///
/// Errors: those of `safetensors::serialize` (a tensor whose data does not match its shape and
/// dtype, a header past the format's size limit), and a metadata value JSON cannot hold.
pub fn serialize_safetensors<S, V, I>(
    tensors: I,
    metadata: &BTreeMap<String, String>,
) -> Result<Vec<u8>, SafeTensorError>
where
    S: AsRef<str> + Ord + std::fmt::Display,
    V: View,
    I: IntoIterator<Item = (S, V)>,
{
    let plain = safetensors::serialize(tensors, None)?;
    if metadata.is_empty() {
        return Ok(plain);
    }
    // `serialize` wrote `n` (u64 LE), then `n` bytes of header, then the data.
    let n = u64::from_le_bytes(plain[..N_LEN].try_into().expect("8-byte prefix")) as usize;
    let header = std::str::from_utf8(&plain[N_LEN..N_LEN + n])
        .expect("safetensors writes a UTF-8 header")
        .trim_end_matches(' ');
    let tensors_json = header
        .strip_prefix('{')
        .and_then(|h| h.strip_suffix('}'))
        .expect("safetensors writes its header as one JSON object");
    let mut new_header = String::with_capacity(header.len() + 64);
    new_header.push_str("{\"__metadata__\":");
    new_header.push_str(&serde_json::to_string(metadata)?);
    if !tensors_json.is_empty() {
        new_header.push(',');
        new_header.push_str(tensors_json);
    }
    new_header.push('}');
    let mut header_bytes = new_header.into_bytes();
    header_bytes.resize(header_bytes.len().next_multiple_of(N_LEN), b' ');
    let data = &plain[N_LEN + n..];
    let mut out = Vec::with_capacity(N_LEN + header_bytes.len() + data.len());
    out.extend((header_bytes.len() as u64).to_le_bytes());
    out.extend(header_bytes);
    out.extend_from_slice(data);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use safetensors::tensor::TensorView;
    use safetensors::{Dtype, SafeTensors};
    use std::collections::HashMap;

    fn metadata(n: usize) -> BTreeMap<String, String> {
        (0..n)
            .map(|i| (format!("key{i:02}"), format!("value \"{i}\"\n")))
            .collect()
    }

    fn tensors(bytes: &[u8]) -> Vec<(&'static str, TensorView<'_>)> {
        vec![
            (
                "b",
                TensorView::new(Dtype::F32, vec![2, 2], &bytes[..16]).unwrap(),
            ),
            (
                "a",
                TensorView::new(Dtype::I64, vec![3], &bytes[16..40]).unwrap(),
            ),
        ]
    }

    #[test]
    fn the_same_contents_give_the_same_bytes() {
        let data: Vec<u8> = (0..40).collect();
        let meta = metadata(12);
        let first = serialize_safetensors(tensors(&data), &meta).unwrap();
        for _ in 0..20 {
            assert_eq!(serialize_safetensors(tensors(&data), &meta).unwrap(), first);
        }
        // What `safetensors::serialize` does with the same table: a `HashMap` order, which
        // differs between maps (so this test would catch a return to it).
        let orders: std::collections::HashSet<Vec<u8>> = (0..20)
            .map(|_| {
                let m: HashMap<String, String> = meta.clone().into_iter().collect();
                safetensors::serialize(tensors(&data), Some(m)).unwrap()
            })
            .collect();
        assert!(
            orders.len() > 1,
            "HashMap order happened to repeat 20 times"
        );
        assert!(orders.iter().all(|b| b.len() == first.len()));
    }

    #[test]
    fn it_reads_back_as_safetensors_with_sorted_metadata() {
        let data: Vec<u8> = (0..40).collect();
        let meta = metadata(12);
        let bytes = serialize_safetensors(tensors(&data), &meta).unwrap();
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        assert_eq!(n % 8, 0);
        let st = SafeTensors::deserialize(&bytes).unwrap();
        assert_eq!(st.tensor("b").unwrap().data(), &data[..16]);
        assert_eq!(st.tensor("a").unwrap().data(), &data[16..40]);
        assert_eq!(st.tensor("a").unwrap().shape(), &[3]);
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        let back: BTreeMap<String, String> =
            header.metadata().clone().unwrap().into_iter().collect();
        assert_eq!(back, meta);
        let text = std::str::from_utf8(&bytes[8..8 + n]).unwrap();
        let positions: Vec<usize> = meta
            .keys()
            .map(|k| text.find(k.as_str()).unwrap())
            .collect();
        assert!(positions.windows(2).all(|w| w[0] < w[1]), "{text}");
    }

    #[test]
    fn empty_metadata_and_no_tensors_are_the_plain_format() {
        let data: Vec<u8> = (0..40).collect();
        let none: Option<HashMap<String, String>> = None;
        assert_eq!(
            serialize_safetensors(tensors(&data), &BTreeMap::new()).unwrap(),
            safetensors::serialize(tensors(&data), none.clone()).unwrap()
        );
        let empty: Vec<(&str, TensorView<'_>)> = Vec::new();
        let meta = metadata(3);
        let bytes = serialize_safetensors(empty, &meta).unwrap();
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        assert_eq!(header.metadata().as_ref().unwrap().len(), 3);
        assert_eq!(SafeTensors::deserialize(&bytes).unwrap().len(), 0);
    }

    #[test]
    fn with_one_key_it_is_what_safetensors_writes() {
        let data: Vec<u8> = (0..40).collect();
        let meta = metadata(1);
        let m: HashMap<String, String> = meta.clone().into_iter().collect();
        assert_eq!(
            serialize_safetensors(tensors(&data), &meta).unwrap(),
            safetensors::serialize(tensors(&data), Some(m)).unwrap()
        );
    }
}
