//! State_dicts saved by `torch.save` (`.pth`, `.pt`): a zip archive (read with the `zip`
//! crate) holding `<name>/data.pkl`, a pickle of the dict, and one raw little-endian file
//! `<name>/data/<key>` per storage. No maintained crate reads PyTorch's pickles (their tensors
//! are persistent ids, `torch._utils._rebuild_tensor_v2` calls and storage classes), so the
//! pickle is run here by a small machine that knows the opcodes `torch.save` writes
//! (protocols 2 to 5) and builds nothing but dicts, lists, tuples, numbers, strings and
//! tensors: a global other than `collections.OrderedDict`, PyTorch's tensor rebuilders and
//! storage classes is refused, so loading a file never runs its code. Tensors of float64 and
//! float32 (widened exactly) are read, in any stride.

use super::naming::NamedTensor;
use std::collections::HashMap;
use std::io::Read;

/// A value on the pickle machine's stack.
#[derive(Clone, Debug)]
enum Val {
    None,
    /// A bool, float or bytes: read past, never needed by a state_dict's tensors.
    Scalar,
    Int(i64),
    Str(String),
    Tuple(Vec<Val>),
    List(Vec<Val>),
    Dict(Vec<(Val, Val)>),
    /// A global the machine knows (module, name).
    Global(String, String),
    /// A storage: its dtype (from the storage class) and its file under `data/`.
    Storage {
        dtype: Dtype,
        key: String,
    },
    Tensor(Tensor),
    Mark,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Dtype {
    F64,
    F32,
}

#[derive(Clone, Debug)]
struct Tensor {
    dtype: Dtype,
    key: String,
    offset: usize,
    shape: Vec<usize>,
    stride: Vec<usize>,
}

/// The globals a state_dict pickle may name.
fn known_global(module: &str, name: &str) -> Result<Val, String> {
    let ok = matches!(
        (module, name),
        ("collections", "OrderedDict")
            | ("torch._utils", "_rebuild_tensor_v2")
            | ("torch._utils", "_rebuild_tensor")
            | ("torch._utils", "_rebuild_parameter")
            | ("torch", "DoubleStorage" | "FloatStorage")
    );
    if ok {
        Ok(Val::Global(module.into(), name.into()))
    } else if module == "torch" && name.ends_with("Storage") {
        Err(format!(
            "a tensor of torch.{name}: rpb reads float64 and float32 tensors only"
        ))
    } else {
        Err(format!(
            "the pickle names {module}.{name}, which is not part of a state_dict of tensors (rpb runs no code from a file)"
        ))
    }
}

/// A little-endian reader over the pickle with its position, for the error messages.
struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.bytes.len())
            .ok_or_else(|| format!("the pickle ends early (at byte {})", self.pos))?;
        let s = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, String> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<usize, String> {
        Ok(u16::from_le_bytes(self.take(2)?.try_into().expect("2")) as usize)
    }
    fn u32(&mut self) -> Result<usize, String> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4")) as usize)
    }
    fn u64(&mut self) -> Result<usize, String> {
        usize::try_from(u64::from_le_bytes(self.take(8)?.try_into().expect("8")))
            .map_err(|_| "a length in the pickle is too large".to_string())
    }
    fn line(&mut self) -> Result<String, String> {
        let rest = &self.bytes[self.pos..];
        let n = rest
            .iter()
            .position(|&b| b == b'\n')
            .ok_or("the pickle ends inside a GLOBAL")?;
        let s = String::from_utf8(rest[..n].to_vec()).map_err(|_| "a GLOBAL is not UTF-8")?;
        self.pos += n + 1;
        Ok(s)
    }
    fn text(&mut self, n: usize) -> Result<String, String> {
        String::from_utf8(self.take(n)?.to_vec()).map_err(|_| "a string is not UTF-8".into())
    }
}

/// Runs the pickle `bytes` and returns the object it builds.
fn unpickle(bytes: &[u8]) -> Result<Val, String> {
    let mut r = Reader { bytes, pos: 0 };
    let mut stack: Vec<Val> = Vec::new();
    let mut memo: HashMap<usize, Val> = HashMap::new();
    let pop = |stack: &mut Vec<Val>| {
        stack
            .pop()
            .ok_or_else(|| "the pickle's stack is empty".to_string())
    };
    let pop_mark = |stack: &mut Vec<Val>| -> Result<Vec<Val>, String> {
        let m = stack
            .iter()
            .rposition(|v| matches!(v, Val::Mark))
            .ok_or("the pickle has no MARK")?;
        let items = stack.split_off(m + 1);
        stack.pop();
        Ok(items)
    };
    loop {
        let at = r.pos;
        let op = r.u8()?;
        match op {
            0x80 => {
                r.u8()?; // PROTO
            }
            0x95 => {
                r.u64()?; // FRAME
            }
            b'.' => return pop(&mut stack), // STOP
            b'(' => stack.push(Val::Mark),
            b')' => stack.push(Val::Tuple(Vec::new())),
            b't' => {
                let items = pop_mark(&mut stack)?;
                stack.push(Val::Tuple(items));
            }
            0x85..=0x87 => {
                let n = (op - 0x84) as usize;
                if stack.len() < n {
                    return Err(format!("a TUPLE{n} on a short stack (at byte {at})"));
                }
                let items = stack.split_off(stack.len() - n);
                stack.push(Val::Tuple(items));
            }
            b']' => stack.push(Val::List(Vec::new())),
            b'a' | b'e' => {
                let items = if op == b'a' {
                    vec![pop(&mut stack)?]
                } else {
                    pop_mark(&mut stack)?
                };
                match stack.last_mut() {
                    Some(Val::List(l)) => l.extend(items),
                    _ => return Err(format!("APPEND to a non-list (at byte {at})")),
                }
            }
            b'}' => stack.push(Val::Dict(Vec::new())),
            b's' | b'u' => {
                let items = if op == b's' {
                    let v = pop(&mut stack)?;
                    let k = pop(&mut stack)?;
                    vec![k, v]
                } else {
                    pop_mark(&mut stack)?
                };
                if items.len() % 2 != 0 {
                    return Err(format!("SETITEMS with an odd count (at byte {at})"));
                }
                match stack.last_mut() {
                    Some(Val::Dict(d)) => {
                        let mut it = items.into_iter();
                        while let (Some(k), Some(v)) = (it.next(), it.next()) {
                            d.push((k, v));
                        }
                    }
                    _ => return Err(format!("SETITEM on a non-dict (at byte {at})")),
                }
            }
            b'X' => {
                let n = r.u32()?;
                stack.push(Val::Str(r.text(n)?));
            }
            0x8c => {
                let n = r.u8()? as usize;
                stack.push(Val::Str(r.text(n)?));
            }
            0x8d => {
                let n = r.u64()?;
                stack.push(Val::Str(r.text(n)?));
            }
            b'C' => {
                let n = r.u8()? as usize;
                r.take(n)?;
                stack.push(Val::Scalar);
            }
            b'B' => {
                let n = r.u32()?;
                r.take(n)?;
                stack.push(Val::Scalar);
            }
            b'J' => stack.push(Val::Int(i64::from(i32::from_le_bytes(
                r.take(4)?.try_into().expect("4"),
            )))),
            b'K' => stack.push(Val::Int(i64::from(r.u8()?))),
            b'M' => stack.push(Val::Int(r.u16()? as i64)),
            0x8a => {
                let n = r.u8()? as usize;
                let b = r.take(n)?;
                if n > 8 {
                    return Err(format!("an integer of {n} bytes (at byte {at})"));
                }
                let mut v: i64 = 0;
                for (i, &x) in b.iter().enumerate() {
                    v |= i64::from(x) << (8 * i);
                }
                if n > 0 && n < 8 && b[n - 1] & 0x80 != 0 {
                    v -= 1i64 << (8 * n);
                }
                stack.push(Val::Int(v));
            }
            b'G' => {
                r.take(8)?;
                stack.push(Val::Scalar);
            }
            b'N' => stack.push(Val::None),
            0x88 | 0x89 => stack.push(Val::Scalar),
            b'c' => {
                let module = r.line()?;
                let name = r.line()?;
                stack.push(known_global(&module, &name)?);
            }
            0x93 => {
                let name = pop(&mut stack)?;
                let module = pop(&mut stack)?;
                match (module, name) {
                    (Val::Str(m), Val::Str(n)) => stack.push(known_global(&m, &n)?),
                    _ => return Err(format!("STACK_GLOBAL of non-strings (at byte {at})")),
                }
            }
            b'q' => {
                let i = r.u8()? as usize;
                memo.insert(i, stack.last().cloned().ok_or("BINPUT on an empty stack")?);
            }
            b'r' => {
                let i = r.u32()?;
                memo.insert(i, stack.last().cloned().ok_or("BINPUT on an empty stack")?);
            }
            0x94 => {
                let i = memo.len();
                memo.insert(i, stack.last().cloned().ok_or("MEMOIZE on an empty stack")?);
            }
            b'h' | b'j' => {
                let i = if op == b'h' {
                    r.u8()? as usize
                } else {
                    r.u32()?
                };
                stack.push(
                    memo.get(&i)
                        .cloned()
                        .ok_or_else(|| format!("BINGET of an unknown memo {i} (at byte {at})"))?,
                );
            }
            b'Q' => {
                // ('storage', storage class, key, location, numel)
                let pid = pop(&mut stack)?;
                let Val::Tuple(t) = pid else {
                    return Err(format!(
                        "a persistent id that is not a tuple (at byte {at})"
                    ));
                };
                let dtype = match t.get(1) {
                    Some(Val::Global(m, n)) if m == "torch" && n == "DoubleStorage" => Dtype::F64,
                    Some(Val::Global(m, n)) if m == "torch" && n == "FloatStorage" => Dtype::F32,
                    _ => {
                        return Err(format!(
                            "a persistent id of no known storage (at byte {at})"
                        ));
                    }
                };
                let key = match t.get(2) {
                    Some(Val::Str(k)) => k.clone(),
                    _ => return Err(format!("a storage without its key (at byte {at})")),
                };
                stack.push(Val::Storage { dtype, key });
            }
            b'R' => {
                let args = pop(&mut stack)?;
                let f = pop(&mut stack)?;
                stack.push(reduce(f, args).map_err(|e| format!("{e} (at byte {at})"))?);
            }
            b'b' => {
                // BUILD: the OrderedDict's `_metadata` (module versions), not needed.
                pop(&mut stack)?;
            }
            _ => {
                return Err(format!(
                    "the pickle opcode 0x{op:02x} at byte {at} is not one torch.save writes for a state_dict"
                ));
            }
        }
    }
}

/// A call (REDUCE) of a known global.
fn reduce(f: Val, args: Val) -> Result<Val, String> {
    let (Val::Global(module, name), Val::Tuple(args)) = (f, args) else {
        return Err("a call of something that is not a known function".into());
    };
    match (module.as_str(), name.as_str()) {
        ("collections", "OrderedDict") => Ok(Val::Dict(Vec::new())),
        ("torch._utils", "_rebuild_parameter") => match args.into_iter().next() {
            Some(t @ Val::Tensor(_)) => Ok(t),
            _ => Err("a parameter without its tensor".into()),
        },
        ("torch._utils", "_rebuild_tensor_v2" | "_rebuild_tensor") => {
            let mut it = args.into_iter();
            let (
                Some(Val::Storage { dtype, key }),
                Some(Val::Int(offset)),
                Some(size),
                Some(stride),
            ) = (it.next(), it.next(), it.next(), it.next())
            else {
                return Err("a tensor whose storage, offset, size or stride is missing".into());
            };
            let dims = |v: Val| -> Result<Vec<usize>, String> {
                match v {
                    Val::Tuple(t) => t
                        .into_iter()
                        .map(|x| match x {
                            Val::Int(i) => usize::try_from(i).map_err(|_| "a negative size".into()),
                            _ => Err("a size that is not an integer".into()),
                        })
                        .collect(),
                    _ => Err("a size that is not a tuple".into()),
                }
            };
            Ok(Val::Tensor(Tensor {
                dtype,
                key,
                offset: usize::try_from(offset).map_err(|_| "a negative storage offset")?,
                shape: dims(size)?,
                stride: dims(stride)?,
            }))
        }
        (m, n) => Err(format!("a call of {m}.{n}")),
    }
}

/// The tensor's values in row-major order, gathered from its storage by its strides.
fn values(t: &Tensor, storage: &[u8]) -> Result<Vec<f64>, String> {
    let width = match t.dtype {
        Dtype::F64 => 8,
        Dtype::F32 => 4,
    };
    let available = storage.len() / width;
    let numel = t
        .shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or("a tensor too large")?;
    if numel > available {
        return Err(format!(
            "a tensor of {numel} elements in a storage of {available}"
        ));
    }
    if t.stride.len() != t.shape.len() {
        return Err("a tensor whose stride and size differ in length".into());
    }
    let mut out = Vec::with_capacity(numel);
    let mut index = vec![0usize; t.shape.len()];
    for _ in 0..numel {
        let mut at = t.offset;
        for (i, s) in index.iter().zip(&t.stride) {
            at = at.checked_add(i * s).ok_or("an index too large")?;
        }
        if at >= available {
            return Err(format!(
                "a tensor element at {at} outside its storage of {available}"
            ));
        }
        let b = &storage[at * width..(at + 1) * width];
        out.push(match t.dtype {
            Dtype::F64 => f64::from_le_bytes(b.try_into().expect("8")),
            Dtype::F32 => f64::from(f32::from_le_bytes(b.try_into().expect("4"))),
        });
        for d in (0..index.len()).rev() {
            index[d] += 1;
            if index[d] < t.shape[d] {
                break;
            }
            index[d] = 0;
        }
    }
    Ok(out)
}

/// The tensors of a `torch.save` archive of a state_dict (or of a dict holding one under
/// `state_dict` or `model_state_dict`), in the dict's order.
pub fn read_torch_archive(bytes: &[u8]) -> Result<Vec<NamedTensor>, String> {
    let mut zip = zip::ZipArchive::new(std::io::Cursor::new(bytes))
        .map_err(|e| format!("not a torch.save zip archive: {e}"))?;
    let names: Vec<String> = zip.file_names().map(str::to_string).collect();
    let pkl = names
        .iter()
        .find(|n| n.ends_with("/data.pkl") || n.as_str() == "data.pkl")
        .ok_or("the archive has no data.pkl (not written by torch.save)")?
        .clone();
    let prefix = &pkl[..pkl.len() - "data.pkl".len()];
    let mut read = |name: &str| -> Result<Vec<u8>, String> {
        let mut f = zip
            .by_name(name)
            .map_err(|e| format!("the archive's {name}: {e}"))?;
        let mut v = Vec::new();
        f.read_to_end(&mut v)
            .map_err(|e| format!("the archive's {name}: {e}"))?;
        Ok(v)
    };
    if let Ok(order) = read(&format!("{prefix}byteorder"))
        && order != b"little"
    {
        return Err("the archive's tensors are big-endian".into());
    }
    let obj = unpickle(&read(&pkl)?)?;
    let Val::Dict(mut items) = obj else {
        return Err("the pickle holds no dict (a state_dict is one)".into());
    };
    // A checkpoint dict holding the state_dict under a usual key.
    if !items.iter().any(|(_, v)| matches!(v, Val::Tensor(_))) {
        let inner = items.iter().position(|(k, v)| {
            matches!(k, Val::Str(s) if s == "state_dict" || s == "model_state_dict")
                && matches!(v, Val::Dict(_))
        });
        match inner.map(|i| items.swap_remove(i).1) {
            Some(Val::Dict(d)) => items = d,
            _ => {
                return Err(
                    "the dict holds no tensors (nor a state_dict or model_state_dict of them)"
                        .into(),
                );
            }
        }
    }
    let mut storages: HashMap<String, Vec<u8>> = HashMap::new();
    let mut out = Vec::new();
    for (k, v) in items {
        let (Val::Str(name), Val::Tensor(t)) = (k, v) else {
            continue; // not a tensor entry (e.g. an epoch number beside the tensors)
        };
        if !storages.contains_key(&t.key) {
            let data = read(&format!("{prefix}data/{}", t.key))?;
            storages.insert(t.key.clone(), data);
        }
        let data = values(&t, &storages[&t.key]).map_err(|e| format!("{name}: {e}"))?;
        out.push(NamedTensor::new(name, t.shape.clone(), data));
    }
    if out.is_empty() {
        return Err("the state_dict holds no tensors".into());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pickle as torch.save writes it for {"w": a 2 × 2 float64 tensor stored transposed
    /// (stride (1, 2)), "b": a float32 vector at offset 1}, protocol 2, with the
    /// OrderedDict's `_metadata` set by BUILD as torch's pickles have it.
    fn pickle() -> Vec<u8> {
        let mut p = vec![0x80, 2];
        p.extend(b"ccollections\nOrderedDict\nq\x00)Rq\x01(");
        let s = |p: &mut Vec<u8>, t: &str| {
            p.push(b'X');
            p.extend((t.len() as u32).to_le_bytes());
            p.extend(t.as_bytes());
        };
        // "w"
        s(&mut p, "w");
        p.extend(b"ctorch._utils\n_rebuild_tensor_v2\nq\x02((");
        s(&mut p, "storage");
        p.extend(b"ctorch\nDoubleStorage\nq\x03");
        s(&mut p, "0");
        s(&mut p, "cpu");
        p.extend(b"K\x04tQK\x00K\x02K\x02\x86K\x01K\x02\x86\x89h\x00)Rtq\x04R");
        // "b"
        s(&mut p, "b");
        p.extend(b"h\x02((");
        s(&mut p, "storage");
        p.extend(b"ctorch\nFloatStorage\n");
        s(&mut p, "1");
        s(&mut p, "cpu");
        p.extend(b"K\x03tQK\x01K\x02\x85K\x01\x85\x89h\x00)RtR");
        p.extend(b"u}X\x09\x00\x00\x00_metadatah\x00)Rsb.");
        p
    }

    #[test]
    fn a_state_dict_pickle_gives_its_tensors_in_any_stride_and_both_dtypes() {
        let Val::Dict(items) = unpickle(&pickle()).unwrap() else {
            panic!("not a dict")
        };
        assert_eq!(items.len(), 2);
        let storage0: Vec<u8> = [1.0f64, 2.0, 3.0, 4.0]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let storage1: Vec<u8> = [9.0f32, 0.1, -2.5]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let (Val::Tensor(w), Val::Tensor(b)) = (&items[0].1, &items[1].1) else {
            panic!("not tensors")
        };
        // Stride (1, 2): w = [[1, 3], [2, 4]] in row-major order.
        assert_eq!(values(w, &storage0).unwrap(), [1.0, 3.0, 2.0, 4.0]);
        assert_eq!(
            values(b, &storage1).unwrap(),
            [f64::from(0.1f32), f64::from(-2.5f32)]
        );
        // A tensor reaching past its storage is refused, not read.
        assert!(values(w, &storage0[..24]).is_err());
    }

    /// The whole archive, as torch.save lays it out: `<name>/data.pkl`, `<name>/byteorder`,
    /// `<name>/data/<key>`, stored.
    #[test]
    fn a_torch_save_archive_gives_its_state_dict() {
        use std::io::Write;
        let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
        let stored = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored);
        let mut add = |name: &str, data: &[u8]| {
            zip.start_file(name, stored).unwrap();
            zip.write_all(data).unwrap();
        };
        add("sd/data.pkl", &pickle());
        add("sd/byteorder", b"little");
        let w: Vec<u8> = [1.0f64, 2.0, 3.0, 4.0]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        add("sd/data/0", &w);
        let b: Vec<u8> = [9.0f32, 0.1, -2.5]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        add("sd/data/1", &b);
        add("sd/version", b"3\n");
        let bytes = zip.finish().unwrap().into_inner();
        let ts = read_torch_archive(&bytes).unwrap();
        assert_eq!(ts.len(), 2);
        assert_eq!(
            (ts[0].name.as_str(), ts[0].shape.as_slice()),
            ("w", &[2, 2][..])
        );
        assert_eq!(ts[0].data, [1.0, 3.0, 2.0, 4.0]);
        assert_eq!(
            (ts[1].name.as_str(), ts[1].shape.as_slice()),
            ("b", &[2][..])
        );
        assert_eq!(ts[1].data, [f64::from(0.1f32), f64::from(-2.5f32)]);
    }

    #[test]
    fn a_pickle_that_would_run_code_or_is_cut_is_refused() {
        let mut p = vec![0x80, 2];
        p.extend(b"cos\nsystem\nX\x02\x00\x00\x00ls\x85R.");
        let e = unpickle(&p).unwrap_err();
        assert!(e.contains("os.system"), "{e}");
        let full = pickle();
        for cut in [3, 40, full.len() / 2, full.len() - 1] {
            assert!(unpickle(&full[..cut]).is_err(), "cut at {cut}");
        }
        let e = unpickle(b"\x80\x02ctorch\nHalfStorage\n.").unwrap_err();
        assert!(e.contains("float64 and float32 tensors only"), "{e}");
    }
}
