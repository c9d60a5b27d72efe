//! Reader for legacy (pre-zip, `torch.save` before 1.6) PyTorch state dicts, without torch.
//!
//! The EfficientNet-Lite0 weights ship only in this format. No crate reads it (serde-pickle has
//! no persistent ids; candle reads the zip format), and a state dict uses a small fixed subset of
//! the pickle protocol, so this implements exactly that subset and rejects anything else by
//! opcode and offset.
//!
//! Layout: pickles of (magic number, protocol version, system info, the state dict, the list of
//! storage keys), then for each key in that order an 8-byte element count and the raw data.

use std::collections::{BTreeMap, HashMap};

use anyhow::{Context, Result, bail, ensure};

const MAGIC: i128 = 0x1950a86a20f9469cfc6c;
const PROTOCOL_VERSION: i64 = 1001;

/// A float tensor from the state dict, contiguous row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct FloatTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

#[derive(Debug, Clone, PartialEq)]
enum Value {
    None,
    Bool(bool),
    Int(i128),
    Float(f64),
    Str(String),
    Tuple(Vec<Value>),
    List(Vec<Value>),
    Dict(Vec<(Value, Value)>),
    Global(String, String),
    /// `persistent_load` argument: for torch, ('storage', type, key, location, numel, view).
    Persistent(Box<Value>),
    Tensor(TensorRef),
    /// Any other reduced object; its content is not needed.
    Object(String),
    Mark,
}

#[derive(Debug, Clone, PartialEq)]
struct TensorRef {
    storage_type: String,
    key: String,
    offset: usize,
    size: Vec<usize>,
    stride: Vec<usize>,
}

/// Read every float tensor of a legacy `.pth` state dict (integer buffers such as
/// `num_batches_tracked` are skipped).
pub fn read_legacy_state_dict(bytes: &[u8]) -> Result<BTreeMap<String, FloatTensor>> {
    let mut r = Reader { bytes, pos: 0 };
    let magic = r.pickle().context("magic number")?;
    ensure!(
        magic == Value::Int(MAGIC),
        "not a legacy PyTorch file (bad magic number {magic:?}); zip-format checkpoints are not supported here"
    );
    let proto = r.pickle().context("protocol version")?;
    ensure!(
        proto == Value::Int(PROTOCOL_VERSION as i128),
        "unsupported legacy protocol {proto:?} (expected {PROTOCOL_VERSION})"
    );
    let sys = r.pickle().context("system info")?;
    if let Value::Dict(items) = &sys {
        let little = items
            .iter()
            .any(|(k, v)| *k == Value::Str("little_endian".into()) && *v == Value::Bool(true));
        ensure!(little, "big-endian checkpoint: not supported");
    }
    let dict = match r.pickle().context("state dict")? {
        Value::Dict(items) => items,
        other => bail!("expected a state dict, found {}", kind(&other)),
    };
    let keys = match r.pickle().context("storage key list")? {
        Value::List(k) => k,
        other => bail!("expected the storage key list, found {}", kind(&other)),
    };
    let mut storages: HashMap<String, &[u8]> = HashMap::new();
    let mut elem_sizes: HashMap<String, usize> = HashMap::new();
    for (_, v) in &dict {
        if let Value::Tensor(t) = v {
            elem_sizes.insert(t.key.clone(), elem_size(&t.storage_type)?);
        }
    }
    for k in keys {
        let Value::Str(key) = k else {
            bail!("storage key is not a string: {}", kind(&k))
        };
        let count = u64::from_le_bytes(r.take(8)?.try_into()?) as usize;
        let esize = *elem_sizes
            .get(&key)
            .with_context(|| format!("storage {key} is not used by any tensor"))?;
        let data = r
            .take(count * esize)
            .with_context(|| format!("data of storage {key} ({count} elements)"))?;
        storages.insert(key, data);
    }
    let mut out = BTreeMap::new();
    for (name, v) in dict {
        let Value::Str(name) = name else { continue };
        let Value::Tensor(t) = v else { continue };
        if t.storage_type != "FloatStorage" {
            continue;
        }
        let raw = storages
            .get(&t.key)
            .with_context(|| format!("tensor {name}: storage {} missing", t.key))?;
        let tensor = gather(raw, &t).with_context(|| format!("tensor {name}"))?;
        out.insert(name, tensor);
    }
    Ok(out)
}

fn elem_size(storage_type: &str) -> Result<usize> {
    Ok(match storage_type {
        "FloatStorage" | "IntStorage" => 4,
        "LongStorage" | "DoubleStorage" => 8,
        "HalfStorage" => 2,
        "ByteStorage" | "BoolStorage" | "CharStorage" => 1,
        other => bail!("unsupported storage type {other}"),
    })
}

/// Apply offset and strides: the converted TF weights are stored transposed in memory.
fn gather(raw: &[u8], t: &TensorRef) -> Result<FloatTensor> {
    ensure!(t.size.len() == t.stride.len(), "size/stride rank mismatch");
    let n: usize = t.size.iter().product();
    let numel = raw.len() / 4;
    let mut data = Vec::with_capacity(n);
    let mut idx = vec![0usize; t.size.len()];
    for _ in 0..n {
        let lin = t.offset + idx.iter().zip(&t.stride).map(|(i, s)| i * s).sum::<usize>();
        ensure!(lin < numel, "element {lin} outside its storage of {numel}");
        let b = &raw[lin * 4..lin * 4 + 4];
        data.push(f32::from_le_bytes([b[0], b[1], b[2], b[3]]));
        for d in (0..idx.len()).rev() {
            idx[d] += 1;
            if idx[d] < t.size[d] {
                break;
            }
            idx[d] = 0;
        }
    }
    Ok(FloatTensor {
        shape: t.size.clone(),
        data,
    })
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::None => "None",
        Value::Bool(_) => "bool",
        Value::Int(_) => "int",
        Value::Float(_) => "float",
        Value::Str(_) => "str",
        Value::Tuple(_) => "tuple",
        Value::List(_) => "list",
        Value::Dict(_) => "dict",
        Value::Global(..) => "global",
        Value::Persistent(_) => "persistent id",
        Value::Tensor(_) => "tensor",
        Value::Object(_) => "object",
        Value::Mark => "mark",
    }
}

struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self.pos.checked_add(n).context("length overflow")?;
        ensure!(
            end <= self.bytes.len(),
            "file truncated at byte {} (needed {n} more bytes)",
            self.pos
        );
        let s = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }

    fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into()?))
    }

    fn line(&mut self) -> Result<String> {
        let rest = &self.bytes[self.pos..];
        let n = rest
            .iter()
            .position(|&b| b == b'\n')
            .context("unterminated GLOBAL")?;
        let s = std::str::from_utf8(&rest[..n])?.to_string();
        self.pos += n + 1;
        Ok(s)
    }

    /// Run one pickle to its STOP opcode.
    fn pickle(&mut self) -> Result<Value> {
        let mut stack: Vec<Value> = Vec::new();
        let mut memo: HashMap<u32, Value> = HashMap::new();
        loop {
            let at = self.pos;
            let op = self.u8()?;
            match op {
                0x80 => {
                    self.u8()?;
                }
                b'.' => return stack.pop().context("STOP on an empty stack"),
                b'(' => stack.push(Value::Mark),
                b'N' => stack.push(Value::None),
                0x88 => stack.push(Value::Bool(true)),
                0x89 => stack.push(Value::Bool(false)),
                b'K' => {
                    let v = self.u8()?;
                    stack.push(Value::Int(v as i128))
                }
                b'M' => {
                    let v = u16::from_le_bytes(self.take(2)?.try_into()?);
                    stack.push(Value::Int(v as i128))
                }
                b'J' => {
                    let v = i32::from_le_bytes(self.take(4)?.try_into()?);
                    stack.push(Value::Int(v as i128))
                }
                0x8a => {
                    let n = self.u8()? as usize;
                    ensure!(n <= 16, "LONG1 of {n} bytes at {at}");
                    let b = self.take(n)?;
                    let mut v: i128 = 0;
                    for (i, &x) in b.iter().enumerate() {
                        v |= (x as i128) << (8 * i);
                    }
                    if n > 0 && n < 16 && b[n - 1] & 0x80 != 0 {
                        v -= 1i128 << (8 * n);
                    }
                    stack.push(Value::Int(v))
                }
                b'G' => {
                    let v = f64::from_be_bytes(self.take(8)?.try_into()?);
                    stack.push(Value::Float(v))
                }
                b'X' => {
                    let n = self.u32()? as usize;
                    let s = std::str::from_utf8(self.take(n)?)?.to_string();
                    stack.push(Value::Str(s))
                }
                0x8c => {
                    let n = self.u8()? as usize;
                    let s = std::str::from_utf8(self.take(n)?)?.to_string();
                    stack.push(Value::Str(s))
                }
                b'c' => {
                    let module = self.line()?;
                    let name = self.line()?;
                    stack.push(Value::Global(module, name))
                }
                b'q' => {
                    let k = self.u8()? as u32;
                    memo.insert(k, top(&stack, at)?.clone());
                }
                b'r' => {
                    let k = self.u32()?;
                    memo.insert(k, top(&stack, at)?.clone());
                }
                b'h' => {
                    let k = self.u8()? as u32;
                    stack.push(
                        memo.get(&k)
                            .with_context(|| format!("BINGET {k} at {at}"))?
                            .clone(),
                    )
                }
                b'j' => {
                    let k = self.u32()?;
                    stack.push(
                        memo.get(&k)
                            .with_context(|| format!("BINGET {k} at {at}"))?
                            .clone(),
                    )
                }
                b')' => stack.push(Value::Tuple(vec![])),
                b']' => stack.push(Value::List(vec![])),
                b'}' => stack.push(Value::Dict(vec![])),
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    ensure!(stack.len() >= n, "TUPLE{n} on a short stack at {at}");
                    let items = stack.split_off(stack.len() - n);
                    stack.push(Value::Tuple(items))
                }
                b't' => {
                    let items = pop_mark(&mut stack, at)?;
                    stack.push(Value::Tuple(items))
                }
                b'a' => {
                    let v = stack.pop().context("APPEND on an empty stack")?;
                    match stack.last_mut() {
                        Some(Value::List(l)) => l.push(v),
                        _ => bail!("APPEND to a non-list at {at}"),
                    }
                }
                b'e' => {
                    let items = pop_mark(&mut stack, at)?;
                    match stack.last_mut() {
                        Some(Value::List(l)) => l.extend(items),
                        _ => bail!("APPENDS to a non-list at {at}"),
                    }
                }
                b's' => {
                    let v = stack.pop().context("SETITEM value")?;
                    let k = stack.pop().context("SETITEM key")?;
                    match stack.last_mut() {
                        Some(Value::Dict(d)) => d.push((k, v)),
                        _ => bail!("SETITEM on a non-dict at {at}"),
                    }
                }
                b'u' => {
                    let items = pop_mark(&mut stack, at)?;
                    ensure!(items.len() % 2 == 0, "SETITEMS with an odd count at {at}");
                    let mut it = items.into_iter();
                    let mut pairs = Vec::new();
                    while let (Some(k), Some(v)) = (it.next(), it.next()) {
                        pairs.push((k, v));
                    }
                    match stack.last_mut() {
                        Some(Value::Dict(d)) => d.extend(pairs),
                        _ => bail!("SETITEMS on a non-dict at {at}"),
                    }
                }
                b'Q' => {
                    let pid = stack.pop().context("BINPERSID on an empty stack")?;
                    stack.push(Value::Persistent(Box::new(pid)))
                }
                b'R' => {
                    let args = stack.pop().context("REDUCE args")?;
                    let func = stack.pop().context("REDUCE callable")?;
                    stack.push(reduce(func, args).with_context(|| format!("REDUCE at {at}"))?)
                }
                b'b' => {
                    // BUILD sets attributes (e.g. `_metadata` of the OrderedDict): not needed.
                    stack.pop().context("BUILD state")?;
                    top(&stack, at)?;
                }
                other => bail!("unsupported pickle opcode 0x{other:02x} at byte {at}"),
            }
        }
    }
}

fn top(stack: &[Value], at: usize) -> Result<&Value> {
    stack
        .last()
        .with_context(|| format!("empty stack at byte {at}"))
}

fn pop_mark(stack: &mut Vec<Value>, at: usize) -> Result<Vec<Value>> {
    let m = stack
        .iter()
        .rposition(|v| *v == Value::Mark)
        .with_context(|| format!("no MARK for the opcode at byte {at}"))?;
    let items = stack.split_off(m + 1);
    stack.pop();
    Ok(items)
}

fn reduce(func: Value, args: Value) -> Result<Value> {
    let Value::Global(module, name) = func else {
        bail!("callable is a {}", kind(&func))
    };
    let Value::Tuple(args) = args else {
        bail!("arguments are a {}", kind(&args))
    };
    match (module.as_str(), name.as_str()) {
        ("collections", "OrderedDict") => Ok(Value::Dict(vec![])),
        ("torch._utils", "_rebuild_tensor_v2") => {
            ensure!(
                args.len() >= 4,
                "_rebuild_tensor_v2 with {} args",
                args.len()
            );
            let Value::Persistent(pid) = &args[0] else {
                bail!("tensor storage is not a persistent id")
            };
            let Value::Tuple(pid) = pid.as_ref() else {
                bail!("storage id is not a tuple")
            };
            let (storage_type, key) = match pid.as_slice() {
                [Value::Str(tag), Value::Global(_, ty), Value::Str(key), ..]
                    if tag == "storage" =>
                {
                    (ty.clone(), key.clone())
                }
                _ => bail!("unexpected storage id {pid:?}"),
            };
            Ok(Value::Tensor(TensorRef {
                storage_type,
                key,
                offset: as_usize(&args[1])?,
                size: as_usizes(&args[2])?,
                stride: as_usizes(&args[3])?,
            }))
        }
        _ => Ok(Value::Object(format!("{module}.{name}"))),
    }
}

fn as_usize(v: &Value) -> Result<usize> {
    match v {
        Value::Int(i) if *i >= 0 => Ok(*i as usize),
        other => bail!("expected a non-negative int, found {other:?}"),
    }
}

fn as_usizes(v: &Value) -> Result<Vec<usize>> {
    match v {
        Value::Tuple(items) => items.iter().map(as_usize).collect(),
        other => bail!("expected a tuple of ints, found {}", kind(other)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A legacy file written by hand: magic, protocol, sys info, {'w': tensor 2x3 with strides
    /// (1, 2) (column-major storage)}, keys, storage.
    fn tiny_file() -> Vec<u8> {
        let mut f = Vec::new();
        // magic as LONG1 (10 bytes)
        f.extend([0x80, 2, 0x8a, 10]);
        f.extend(&MAGIC.to_le_bytes()[..10]);
        f.push(b'.');
        f.extend([0x80, 2, b'M']);
        f.extend(1001u16.to_le_bytes());
        f.push(b'.');
        f.extend([0x80, 2, b'}', b'(']);
        push_str(&mut f, "little_endian");
        f.extend([0x88, b'u', b'.']);
        // state dict
        f.extend([0x80, 2]);
        f.extend(b"ccollections\nOrderedDict\n");
        f.extend([b'q', 0, b')', b'R', b'(']);
        push_str(&mut f, "w");
        f.extend(b"ctorch._utils\n_rebuild_tensor_v2\n");
        f.extend([b'(', b'(']);
        push_str(&mut f, "storage");
        f.extend(b"ctorch\nFloatStorage\n");
        push_str(&mut f, "42");
        push_str(&mut f, "cpu");
        f.extend([b'K', 6, b'N', b't', b'Q', b'K', 0]);
        f.extend([b'K', 2, b'K', 3, 0x86, b'K', 1, b'K', 2, 0x86, 0x89]);
        f.extend([b'h', 0, b')', b'R', b't', b'R', b'u']);
        f.extend([b'}', b'b', b'.']);
        // keys
        f.extend([0x80, 2, b']', b'(']);
        push_str(&mut f, "42");
        f.extend([b'e', b'.']);
        f.extend(6u64.to_le_bytes());
        for v in [0.0f32, 3.0, 1.0, 4.0, 2.0, 5.0] {
            f.extend(v.to_le_bytes());
        }
        f
    }

    fn push_str(f: &mut Vec<u8>, s: &str) {
        f.push(b'X');
        f.extend((s.len() as u32).to_le_bytes());
        f.extend(s.as_bytes());
    }

    #[test]
    fn reads_strided_tensor() {
        let sd = read_legacy_state_dict(&tiny_file()).unwrap();
        let w = &sd["w"];
        assert_eq!(w.shape, vec![2, 3]);
        assert_eq!(w.data, vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    }

    #[test]
    fn truncation_and_garbage_are_reported() {
        let f = tiny_file();
        let err = read_legacy_state_dict(&f[..f.len() - 3]).unwrap_err();
        assert!(format!("{err:#}").contains("truncated"), "{err:#}");
        let err = read_legacy_state_dict(b"PK\x03\x04rest").unwrap_err();
        assert!(format!("{err:#}").contains("opcode"), "{err:#}");
    }
}
