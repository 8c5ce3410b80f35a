//! A protobuf message encoder, enough for TensorBoard's `Event` ([`crate::tensorboard`]) and
//! ONNX's `ModelProto` ([`crate::onnx`]): fields are appended in the order written, which the
//! wire format allows.
//!
//! Wire types: 0 varint (ints, enums), 1 fixed 64-bit (double), 2 length-delimited (strings,
//! bytes, embedded messages, packed repeated scalars), 5 fixed 32-bit (float).

/// An encoded message under construction.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct Proto(Vec<u8>);

impl Proto {
    pub(crate) fn new() -> Proto {
        Proto::default()
    }

    /// The encoded bytes.
    pub(crate) fn into_bytes(self) -> Vec<u8> {
        self.0
    }

    fn key(&mut self, field: u32, wire: u8) {
        varint(&mut self.0, u64::from(field) << 3 | u64::from(wire));
    }

    /// An integer or enum field (negative values as 10-byte two's complement, as protobuf's
    /// `int64`).
    pub(crate) fn int(&mut self, field: u32, x: i64) -> &mut Self {
        self.key(field, 0);
        varint(&mut self.0, x as u64);
        self
    }

    pub(crate) fn double(&mut self, field: u32, x: f64) -> &mut Self {
        self.key(field, 1);
        self.0.extend_from_slice(&x.to_le_bytes());
        self
    }

    pub(crate) fn float(&mut self, field: u32, x: f32) -> &mut Self {
        self.key(field, 5);
        self.0.extend_from_slice(&x.to_le_bytes());
        self
    }

    pub(crate) fn bytes(&mut self, field: u32, data: &[u8]) -> &mut Self {
        self.key(field, 2);
        varint(&mut self.0, data.len() as u64);
        self.0.extend_from_slice(data);
        self
    }

    pub(crate) fn str(&mut self, field: u32, s: &str) -> &mut Self {
        self.bytes(field, s.as_bytes())
    }

    pub(crate) fn message(&mut self, field: u32, m: &Proto) -> &mut Self {
        self.bytes(field, &m.0)
    }
}

fn varint(out: &mut Vec<u8>, mut x: u64) {
    while x >= 0x80 {
        out.push((x as u8) | 0x80);
        x >>= 7;
    }
    out.push(x as u8);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Protobuf's documentation example: field 1 = 150 encodes as `08 96 01`; a string field 2
    /// "testing" as `12 07 74 65 73 74 69 6e 67`; -1 takes ten bytes.
    #[test]
    fn encodes_the_documented_examples() {
        assert_eq!(
            Proto::new().int(1, 150).clone().into_bytes(),
            [0x08, 0x96, 0x01]
        );
        let mut want = vec![0x12, 0x07];
        want.extend_from_slice(b"testing");
        assert_eq!(Proto::new().str(2, "testing").clone().into_bytes(), want);
        let minus_one = Proto::new().int(1, -1).clone().into_bytes();
        assert_eq!(minus_one.len(), 11);
        assert_eq!(minus_one[10], 0x01);
    }
}
