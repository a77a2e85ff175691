//! The wire decoder: a serde deserializer for the bytes `wire::encode` writes (bincode 2,
//! fixed-width little-endian integers, u64 lengths, u32 enum variant indices, u8 option tags),
//! written by hand so that nothing a sender claims is believed before the bytes are there.
//!
//! Every length prefix is checked against the bytes that remain before anything is allocated
//! (each element of a sequence takes at least one byte, so a length beyond the remaining bytes
//! cannot be honest); serde's own `Vec` visitor then preallocates at most what its cautious
//! size hint allows. bincode's decoder, by contrast, allocates a claimed string length first:
//! a 24-byte payload claiming 2^44 bytes aborted the trainer. Errors name the field path
//! (`demo.frames[0].a`) so that a sender learns where its bytes went wrong.

use std::fmt;

use serde::de::{self, DeserializeSeed, IntoDeserializer, Visitor};

/// Where in the message a decode failed, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    pub path: String,
    pub detail: String,
}

impl fmt::Display for FieldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.path.is_empty() {
            write!(f, "{}", self.detail)
        } else {
            write!(f, "at {}: {}", self.path, self.detail)
        }
    }
}

impl std::error::Error for FieldError {}

impl de::Error for FieldError {
    fn custom<T: fmt::Display>(msg: T) -> Self {
        // The path is filled in by the reader that sees the error come back.
        FieldError {
            path: String::new(),
            detail: msg.to_string(),
        }
    }
}

#[derive(Debug, Clone, Copy)]
enum Segment {
    Field(&'static str),
    Index(u64),
}

/// Reads one message from `bytes`; returns it with the number of bytes it used.
pub fn decode_prefix<T: de::DeserializeOwned>(bytes: &[u8]) -> Result<(T, usize), FieldError> {
    let mut reader = Reader {
        bytes,
        pos: 0,
        path: Vec::with_capacity(8),
    };
    let value = T::deserialize(&mut reader)?;
    Ok((value, reader.pos))
}

struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
    path: Vec<Segment>,
}

impl<'a> Reader<'a> {
    fn remaining(&self) -> usize {
        self.bytes.len() - self.pos
    }

    fn path(&self) -> String {
        let mut out = String::new();
        for s in &self.path {
            match s {
                Segment::Field(name) => {
                    if !out.is_empty() {
                        out.push('.');
                    }
                    out.push_str(name);
                }
                Segment::Index(i) => {
                    out.push('[');
                    out.push_str(&i.to_string());
                    out.push(']');
                }
            }
        }
        out
    }

    fn fail(&self, detail: String) -> FieldError {
        FieldError {
            path: self.path(),
            detail,
        }
    }

    /// An error from serde's visitors (which know no path) gets the path where it happened.
    fn locate(&self, e: FieldError) -> FieldError {
        if e.path.is_empty() && !self.path.is_empty() {
            FieldError {
                path: self.path(),
                detail: e.detail,
            }
        } else {
            e
        }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], FieldError> {
        if n > self.remaining() {
            return Err(self.fail(format!(
                "needs {n} bytes but only {} remain",
                self.remaining()
            )));
        }
        let out = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(out)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], FieldError> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(N)?);
        Ok(out)
    }

    /// A length prefix, believed only if that many elements of at least one byte can follow.
    fn length(&mut self) -> Result<usize, FieldError> {
        let n = u64::from_le_bytes(self.array()?);
        match usize::try_from(n) {
            Ok(len) if len <= self.remaining() => Ok(len),
            _ => Err(self.fail(format!(
                "claims a length of {n} but only {} bytes remain",
                self.remaining()
            ))),
        }
    }

    fn tag(&mut self, what: &str) -> Result<bool, FieldError> {
        match self.array::<1>()?[0] {
            0 => Ok(false),
            1 => Ok(true),
            b => Err(self.fail(format!("{b} is not {what} (0 or 1)"))),
        }
    }

    fn utf8(&mut self) -> Result<&'a str, FieldError> {
        let len = self.length()?;
        let bytes = self.take(len)?;
        std::str::from_utf8(bytes).map_err(|_| self.fail("is not valid UTF-8".into()))
    }

    fn within<T>(
        &mut self,
        segment: Segment,
        f: impl FnOnce(&mut Self) -> Result<T, FieldError>,
    ) -> Result<T, FieldError> {
        self.path.push(segment);
        let out = f(self).map_err(|e| self.locate(e));
        self.path.pop();
        out
    }
}

fn unsupported(what: &str) -> FieldError {
    FieldError {
        path: String::new(),
        detail: format!("the wire format has no {what}"),
    }
}

macro_rules! fixed {
    ($($method:ident $visit:ident $ty:ty;)*) => {$(
        fn $method<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, FieldError> {
            let v = <$ty>::from_le_bytes(self.array()?);
            visitor.$visit(v).map_err(|e| self.locate(e))
        }
    )*};
}

impl<'de> de::Deserializer<'de> for &mut Reader<'de> {
    type Error = FieldError;

    fixed! {
        deserialize_u8 visit_u8 u8;
        deserialize_u16 visit_u16 u16;
        deserialize_u32 visit_u32 u32;
        deserialize_u64 visit_u64 u64;
        deserialize_u128 visit_u128 u128;
        deserialize_i8 visit_i8 i8;
        deserialize_i16 visit_i16 i16;
        deserialize_i32 visit_i32 i32;
        deserialize_i64 visit_i64 i64;
        deserialize_i128 visit_i128 i128;
        deserialize_f32 visit_f32 f32;
        deserialize_f64 visit_f64 f64;
    }

    fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, FieldError> {
        Err(unsupported("self-describing values"))
    }

    fn deserialize_ignored_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, FieldError> {
        Err(unsupported("ignored values"))
    }

    fn deserialize_bool<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, FieldError> {
        let b = self.tag("a bool")?;
        visitor.visit_bool(b)
    }

    fn deserialize_char<V: Visitor<'de>>(self, _: V) -> Result<V::Value, FieldError> {
        Err(unsupported("char"))
    }

    fn deserialize_str<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, FieldError> {
        let s = self.utf8()?;
        visitor.visit_borrowed_str(s).map_err(|e| self.locate(e))
    }

    fn deserialize_string<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, FieldError> {
        self.deserialize_str(visitor)
    }

    fn deserialize_bytes<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, FieldError> {
        let len = self.length()?;
        let b = self.take(len)?;
        visitor.visit_borrowed_bytes(b).map_err(|e| self.locate(e))
    }

    fn deserialize_byte_buf<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, FieldError> {
        self.deserialize_bytes(visitor)
    }

    fn deserialize_option<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, FieldError> {
        if self.tag("an option tag")? {
            visitor.visit_some(self)
        } else {
            visitor.visit_none()
        }
    }

    fn deserialize_unit<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, FieldError> {
        visitor.visit_unit()
    }

    fn deserialize_unit_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        visitor: V,
    ) -> Result<V::Value, FieldError> {
        visitor.visit_unit()
    }

    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        visitor: V,
    ) -> Result<V::Value, FieldError> {
        visitor.visit_newtype_struct(self)
    }

    fn deserialize_seq<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, FieldError> {
        let len = self.length()?;
        visitor.visit_seq(Items::new(self, None, len))
    }

    fn deserialize_tuple<V: Visitor<'de>>(
        self,
        len: usize,
        visitor: V,
    ) -> Result<V::Value, FieldError> {
        visitor.visit_seq(Items::new(self, None, len))
    }

    fn deserialize_tuple_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        len: usize,
        visitor: V,
    ) -> Result<V::Value, FieldError> {
        self.deserialize_tuple(len, visitor)
    }

    fn deserialize_map<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, FieldError> {
        // A map entry (key and value) takes at least two bytes; `length` checked one.
        let len = self.length()?;
        visitor.visit_map(Items::new(self, None, len))
    }

    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        fields: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, FieldError> {
        visitor.visit_seq(Items::new(self, Some(fields), fields.len()))
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        name: &'static str,
        variants: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, FieldError> {
        let index = u32::from_le_bytes(self.array()?);
        if index as usize >= variants.len() {
            return Err(self.fail(format!("{index} is not a variant of {name}")));
        }
        visitor.visit_enum(Variant {
            reader: self,
            index,
        })
    }

    fn deserialize_identifier<V: Visitor<'de>>(self, _: V) -> Result<V::Value, FieldError> {
        Err(unsupported("identifiers"))
    }

    fn is_human_readable(&self) -> bool {
        false
    }
}

/// The elements of a sequence, tuple or map, or the fields of a struct (named in the path).
struct Items<'r, 'de> {
    reader: &'r mut Reader<'de>,
    fields: Option<&'static [&'static str]>,
    next: usize,
    len: usize,
}

impl<'r, 'de> Items<'r, 'de> {
    fn new(
        reader: &'r mut Reader<'de>,
        fields: Option<&'static [&'static str]>,
        len: usize,
    ) -> Self {
        Items {
            reader,
            fields,
            next: 0,
            len,
        }
    }

    fn segment(&self) -> Segment {
        match self.fields {
            Some(names) => Segment::Field(names[self.next]),
            None => Segment::Index(self.next as u64),
        }
    }

    /// Reads the current item (a key does not move on to the next: its value does).
    fn current<T: DeserializeSeed<'de>>(&mut self, seed: T) -> Result<T::Value, FieldError> {
        let segment = self.segment();
        self.reader.within(segment, |r| seed.deserialize(&mut *r))
    }
}

impl<'de> de::SeqAccess<'de> for Items<'_, 'de> {
    type Error = FieldError;

    fn next_element_seed<T: DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> Result<Option<T::Value>, FieldError> {
        if self.next == self.len {
            return Ok(None);
        }
        let element = self.current(seed);
        self.next += 1;
        element.map(Some)
    }

    fn size_hint(&self) -> Option<usize> {
        Some(self.len - self.next)
    }
}

impl<'de> de::MapAccess<'de> for Items<'_, 'de> {
    type Error = FieldError;

    fn next_key_seed<K: DeserializeSeed<'de>>(
        &mut self,
        seed: K,
    ) -> Result<Option<K::Value>, FieldError> {
        if self.next == self.len {
            return Ok(None);
        }
        self.current(seed).map(Some)
    }

    fn next_value_seed<V: DeserializeSeed<'de>>(
        &mut self,
        seed: V,
    ) -> Result<V::Value, FieldError> {
        let value = self.current(seed);
        self.next += 1;
        value
    }

    fn size_hint(&self) -> Option<usize> {
        Some(self.len - self.next)
    }
}

struct Variant<'r, 'de> {
    reader: &'r mut Reader<'de>,
    index: u32,
}

impl<'r, 'de> de::EnumAccess<'de> for Variant<'r, 'de> {
    type Error = FieldError;
    type Variant = &'r mut Reader<'de>;

    fn variant_seed<V: DeserializeSeed<'de>>(
        self,
        seed: V,
    ) -> Result<(V::Value, Self::Variant), FieldError> {
        let de: de::value::U32Deserializer<FieldError> = self.index.into_deserializer();
        let value = seed.deserialize(de)?;
        Ok((value, self.reader))
    }
}

impl<'de> de::VariantAccess<'de> for &mut Reader<'de> {
    type Error = FieldError;

    fn unit_variant(self) -> Result<(), FieldError> {
        Ok(())
    }

    fn newtype_variant_seed<T: DeserializeSeed<'de>>(
        self,
        seed: T,
    ) -> Result<T::Value, FieldError> {
        seed.deserialize(self)
    }

    fn tuple_variant<V: Visitor<'de>>(
        self,
        len: usize,
        visitor: V,
    ) -> Result<V::Value, FieldError> {
        de::Deserializer::deserialize_tuple(self, len, visitor)
    }

    fn struct_variant<V: Visitor<'de>>(
        self,
        fields: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, FieldError> {
        de::Deserializer::deserialize_struct(self, "", fields, visitor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize, PartialEq)]
    struct Inner {
        name: String,
        xs: Vec<f64>,
    }

    #[derive(Debug, Deserialize, PartialEq)]
    struct Outer {
        dt: f64,
        inner: Vec<Inner>,
        flag: Option<bool>,
    }

    fn u64le(v: u64) -> [u8; 8] {
        v.to_le_bytes()
    }

    #[test]
    fn a_claimed_length_beyond_the_payload_is_refused_before_allocating() {
        // The 24-byte attack on the trainer: an f64, one element, then a string of 2^44 bytes.
        let mut bytes = Vec::new();
        bytes.extend(1.0f64.to_le_bytes());
        bytes.extend(u64le(1));
        bytes.extend(u64le(1 << 44));
        let e = decode_prefix::<Outer>(&bytes).unwrap_err();
        assert_eq!(e.path, "inner[0].name");
        assert_eq!(
            e.detail,
            "claims a length of 17592186044416 but only 0 bytes remain"
        );
    }

    #[test]
    fn errors_name_the_field_and_what_is_wrong() {
        let mut ok = Vec::new();
        ok.extend(0.5f64.to_le_bytes());
        ok.extend(u64le(1));
        ok.extend(u64le(2));
        ok.extend(b"ab");
        ok.extend(u64le(1));
        ok.extend(2.0f64.to_le_bytes());
        ok.extend([1u8, 0]);
        let (v, used) = decode_prefix::<Outer>(&ok).unwrap();
        assert_eq!(used, ok.len());
        assert_eq!(
            v,
            Outer {
                dt: 0.5,
                inner: vec![Inner {
                    name: "ab".into(),
                    xs: vec![2.0]
                }],
                flag: Some(false)
            }
        );
        let cases: [(usize, u8, &str, &str); 4] = [
            (ok.len() - 2, 7, "flag", "7 is not an option tag (0 or 1)"),
            (ok.len() - 1, 9, "flag", "9 is not a bool (0 or 1)"),
            (24, 0xff, "inner[0].name", "is not valid UTF-8"),
            (
                26,
                11,
                "inner[0].xs",
                "claims a length of 11 but only 10 bytes remain",
            ),
        ];
        for (at, byte, path, detail) in cases {
            let mut bad = ok.clone();
            bad[at] = byte;
            let e = decode_prefix::<Outer>(&bad).unwrap_err();
            assert_eq!(
                (e.path.as_str(), e.detail.as_str()),
                (path, detail),
                "byte {at}"
            );
        }
        let e = decode_prefix::<Outer>(&ok[..30]).unwrap_err();
        assert_eq!(
            (e.path.as_str(), e.detail.as_str()),
            ("inner[0].xs", "needs 8 bytes but only 4 remain")
        );
        let e = decode_prefix::<Outer>(&ok[..38]).unwrap_err();
        assert_eq!(
            (e.path.as_str(), e.detail.as_str()),
            ("inner[0].xs[0]", "needs 8 bytes but only 4 remain")
        );
    }

    #[test]
    fn an_enum_index_past_its_variants_is_named() {
        #[derive(Debug, Deserialize)]
        #[allow(dead_code)]
        enum Mode {
            A,
            B,
        }
        #[derive(Debug, Deserialize)]
        #[allow(dead_code)]
        struct Holder {
            mode: Mode,
        }
        let e = decode_prefix::<Holder>(&5u32.to_le_bytes()).unwrap_err();
        assert_eq!(e.to_string(), "at mode: 5 is not a variant of Mode");
    }
}
