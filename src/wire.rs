//! The bytes ranks exchange: numbers in little-endian order, written and read back in the same
//! sequence by the same code. No framing beyond a length before each vector; both ends are the
//! same walker binary (the job's first exchange checks that, see [`super::Team::agree`]).

/// Builds a message.
#[derive(Default)]
pub(crate) struct Writer {
    pub(crate) bytes: Vec<u8>,
}

impl Writer {
    pub(crate) fn u64(&mut self, v: u64) -> &mut Self {
        self.bytes.extend_from_slice(&v.to_le_bytes());
        self
    }
    pub(crate) fn f64(&mut self, v: f64) -> &mut Self {
        self.u64(v.to_bits())
    }
    pub(crate) fn f64s(&mut self, v: &[f64]) -> &mut Self {
        self.u64(v.len() as u64);
        for &x in v {
            self.f64(x);
        }
        self
    }
    pub(crate) fn u64s(&mut self, v: impl ExactSizeIterator<Item = u64>) -> &mut Self {
        self.u64(v.len() as u64);
        for x in v {
            self.u64(x);
        }
        self
    }
    pub(crate) fn bools(&mut self, v: &[bool]) -> &mut Self {
        self.u64(v.len() as u64);
        self.bytes.extend(v.iter().map(|&b| u8::from(b)));
        self
    }
    pub(crate) fn text(&mut self, s: &str) -> &mut Self {
        self.u64(s.len() as u64);
        self.bytes.extend_from_slice(s.as_bytes());
        self
    }
}

/// Reads a message written by [`Writer`] in the same order. A short or malformed message is a
/// bug (both ends run the same code), reported as such rather than as the user's input.
pub(crate) struct Reader<'a> {
    bytes: &'a [u8],
}

const GARBLED: &str = "a message between ranks was cut short (ranks running different walkers?)";

impl<'a> Reader<'a> {
    pub(crate) fn new(bytes: &'a [u8]) -> Reader<'a> {
        Reader { bytes }
    }
    fn take(&mut self, n: usize) -> &'a [u8] {
        assert!(self.bytes.len() >= n, "{GARBLED}");
        let (head, rest) = self.bytes.split_at(n);
        self.bytes = rest;
        head
    }
    pub(crate) fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take(8).try_into().expect("8 bytes"))
    }
    pub(crate) fn usize(&mut self) -> usize {
        usize::try_from(self.u64()).expect(GARBLED)
    }
    pub(crate) fn f64(&mut self) -> f64 {
        f64::from_bits(self.u64())
    }
    pub(crate) fn f64s(&mut self) -> Vec<f64> {
        let n = self.usize();
        (0..n).map(|_| self.f64()).collect()
    }
    pub(crate) fn u64s(&mut self) -> Vec<u64> {
        let n = self.usize();
        (0..n).map(|_| self.u64()).collect()
    }
    pub(crate) fn bools(&mut self) -> Vec<bool> {
        let n = self.usize();
        self.take(n).iter().map(|&b| b != 0).collect()
    }
    pub(crate) fn text(&mut self) -> String {
        let n = self.usize();
        String::from_utf8_lossy(self.take(n)).into_owned()
    }
    /// Whether everything was read.
    pub(crate) fn is_done(&self) -> bool {
        self.bytes.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every kind comes back as written, NaN payloads and signed zeros included.
    #[test]
    fn values_come_back_in_order_and_bit_exact() {
        let odd = [
            f64::from_bits(0x7ff8_0000_dead_beef),
            -0.0,
            f64::MIN_POSITIVE / 3.0,
        ];
        let mut w = Writer::default();
        w.u64(7)
            .f64s(&odd)
            .bools(&[true, false, true])
            .text("rank 1")
            .u64s([u64::MAX, 0].into_iter());
        let mut r = Reader::new(&w.bytes);
        assert_eq!(r.u64(), 7);
        let back: Vec<u64> = r.f64s().iter().map(|x| x.to_bits()).collect();
        assert_eq!(back, odd.map(f64::to_bits));
        assert_eq!(r.bools(), [true, false, true]);
        assert_eq!(r.text(), "rank 1");
        assert_eq!(r.u64s(), [u64::MAX, 0]);
        assert!(r.is_done());
    }

    #[test]
    #[should_panic(expected = "cut short")]
    fn a_short_message_is_reported() {
        let mut w = Writer::default();
        w.f64s(&[1.0, 2.0]);
        Reader::new(&w.bytes[..12]).f64s();
    }
}
