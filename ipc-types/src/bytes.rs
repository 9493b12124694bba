//! The wire types as explicit little-endian bytes, for transports that
//! leave the host (hosts may differ in byte order and alignment, so a
//! `repr(C)` copy is not a format there).
//!
//! Every message starts with a 4-byte magic naming its kind; then every
//! field of the `repr(C)` type in declaration order, integers and floats
//! little-endian (floats by their IEEE-754 bits, so a state crosses hosts
//! bit for bit), arrays element by element. The types have no padding
//! ([`crate::wire`] asserts it), so on a little-endian host the fields'
//! bytes equal the struct's memory, which a test checks. The layout
//! belongs to [`crate::PROTOCOL_VERSION`]: any change bumps it.
//!
//! | message | layout |
//! |---|---|
//! | snapshot | `FPFS`, [`SnapshotHeader`] (240 B), `capacity` x [`RobotSlot`] (64 B each) |
//! | report | `FPFR`, [`Report`] (104 B) |
//! | announcement | `FPFA`, [`AnnounceHeader`] (56 B), run id (u32 length, UTF-8), scenario (`len` bytes of UTF-8 JSON) |

use crate::wire::{AnnounceHeader, Report, RobotSlot, SnapshotHeader, TRAIL_LEN};

/// Magic of a snapshot message.
pub const SNAPSHOT_MAGIC: [u8; 4] = *b"FPFS";
/// Magic of a report message.
pub const REPORT_MAGIC: [u8; 4] = *b"FPFR";
/// Magic of an announcement message.
pub const ANNOUNCE_MAGIC: [u8; 4] = *b"FPFA";

/// Encoded size of a [`SnapshotHeader`].
pub const SNAPSHOT_HEADER_BYTES: usize = std::mem::size_of::<SnapshotHeader>();
/// Encoded size of a [`RobotSlot`].
pub const SLOT_BYTES: usize = std::mem::size_of::<RobotSlot>();
/// Encoded size of a report message (magic included).
pub const REPORT_MESSAGE_BYTES: usize = 4 + std::mem::size_of::<Report>();

/// Why bytes are not a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The message is shorter or longer than its layout.
    #[error("{what}: {got} bytes where the layout has {want}")]
    Length {
        /// The message kind.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The layout's.
        want: usize,
    },
    /// The message does not start with the expected magic.
    #[error("{what}: wrong magic {got:?} (another kind of message, or not this protocol)")]
    Magic {
        /// The message kind.
        what: &'static str,
        /// The bytes found.
        got: [u8; 4],
    },
    /// A text field is not UTF-8.
    #[error("{0}: not UTF-8")]
    Utf8(&'static str),
}

/// Where encoded bytes go: a buffer, or a checksum fed the same bytes.
trait Sink {
    fn put(&mut self, b: &[u8]);
}

impl Sink for Vec<u8> {
    fn put(&mut self, b: &[u8]) {
        self.extend_from_slice(b);
    }
}

/// FNV-1a over 64-bit words of the encoded bytes (a field's bytes, in
/// little-endian words of up to 8, the last one zero-extended): a word per
/// multiply, since the checksum runs in every robot every tick.
struct Fnv1a(u64);

impl Sink for Fnv1a {
    fn put(&mut self, b: &[u8]) {
        for w in b.chunks(8) {
            let mut word = [0u8; 8];
            word[..w.len()].copy_from_slice(w);
            self.0 = (self.0 ^ u64::from_le_bytes(word)).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}

/// Appends little-endian fields to a sink.
struct Put<'a, S: Sink = Vec<u8>>(&'a mut S);

impl<S: Sink> Put<'_, S> {
    fn u32(&mut self, v: u32) -> &mut Self {
        self.0.put(&v.to_le_bytes());
        self
    }
    fn i32(&mut self, v: i32) -> &mut Self {
        self.0.put(&v.to_le_bytes());
        self
    }
    fn u64(&mut self, v: u64) -> &mut Self {
        self.0.put(&v.to_le_bytes());
        self
    }
    fn f64s(&mut self, v: &[f64]) -> &mut Self {
        for x in v {
            self.0.put(&x.to_le_bytes());
        }
        self
    }
    fn bytes(&mut self, v: &[u8]) -> &mut Self {
        self.0.put(v);
        self
    }
}

/// The checksum a [`SnapshotHeader`] carries in `check`: FNV-1a (64-bit,
/// over words, folded to 32 bits) of its little-endian encoding with
/// `check` read as zero, so that every host computes the same value from
/// the same fields.
pub fn header_checksum(h: &SnapshotHeader) -> u32 {
    let mut f = Fnv1a(0xcbf2_9ce4_8422_2325);
    put_header_fields(&mut Put(&mut f), h, 0);
    (f.0 ^ (f.0 >> 32)) as u32
}

/// Reads little-endian fields from a slice whose length was checked.
struct Take<'a>(&'a [u8]);

impl Take<'_> {
    fn array<const K: usize>(&mut self) -> [u8; K] {
        let (head, rest) = self.0.split_at(K);
        self.0 = rest;
        head.try_into().unwrap_or([0; K])
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.array())
    }
    fn i32(&mut self) -> i32 {
        i32::from_le_bytes(self.array())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.array())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.array())
    }
    fn f64x2(&mut self) -> [f64; 2] {
        [self.f64(), self.f64()]
    }
}

fn check_magic(what: &'static str, bytes: &[u8], magic: [u8; 4]) -> Result<(), DecodeError> {
    let got: [u8; 4] =
        bytes
            .get(..4)
            .and_then(|m| m.try_into().ok())
            .ok_or(DecodeError::Length {
                what,
                got: bytes.len(),
                want: 4,
            })?;
    if got == magic {
        Ok(())
    } else {
        Err(DecodeError::Magic { what, got })
    }
}

fn check_len(what: &'static str, got: usize, want: usize) -> Result<(), DecodeError> {
    if got == want {
        Ok(())
    } else {
        Err(DecodeError::Length { what, got, want })
    }
}

fn put_header(p: &mut Put<'_>, h: &SnapshotHeader) {
    put_header_fields(p, h, h.check);
}

fn put_header_fields<S: Sink>(p: &mut Put<'_, S>, h: &SnapshotHeader, check: u32) {
    p.u32(h.protocol_version)
        .u32(h.kind)
        .u64(h.tick)
        .u64(h.generation);
    p.bytes(&h.scenario_hash).u32(h.capacity).u32(h.members);
    p.f64s(&h.va_pos)
        .f64s(&h.va_vel)
        .f64s(&h.shape_axes)
        .f64s(&h.shape_heading)
        .u32(h.deadline_ms)
        .u32(h.ordered);
    for t in &h.trail {
        p.f64s(t);
    }
    p.u32(h.trail_len).u32(check);
}

fn take_header(t: &mut Take<'_>) -> SnapshotHeader {
    SnapshotHeader {
        protocol_version: t.u32(),
        kind: t.u32(),
        tick: t.u64(),
        generation: t.u64(),
        scenario_hash: t.array(),
        capacity: t.u32(),
        members: t.u32(),
        va_pos: t.f64x2(),
        va_vel: t.f64x2(),
        shape_axes: t.f64x2(),
        shape_heading: t.f64x2(),
        deadline_ms: t.u32(),
        ordered: t.u32(),
        trail: std::array::from_fn::<_, TRAIL_LEN, _>(|_| t.f64x2()),
        trail_len: t.u32(),
        check: t.u32(),
    }
}

fn put_slot(p: &mut Put<'_>, s: &RobotSlot) {
    p.u32(s.id)
        .u32(s.status)
        .u64(s.incarnation)
        .f64s(&s.pos)
        .f64s(&s.vel);
    p.u32(s.order)
        .i32(s.order_cell[0])
        .i32(s.order_cell[1])
        .u32(s.follow);
}

fn take_slot(t: &mut Take<'_>) -> RobotSlot {
    RobotSlot {
        id: t.u32(),
        status: t.u32(),
        incarnation: t.u64(),
        pos: t.f64x2(),
        vel: t.f64x2(),
        order: t.u32(),
        order_cell: [t.i32(), t.i32()],
        follow: t.u32(),
    }
}

/// Encodes a snapshot (`header.capacity` should equal `slots.len()`) into `out`.
pub fn encode_snapshot(
    header: &SnapshotHeader,
    slots: impl ExactSizeIterator<Item = RobotSlot>,
    out: &mut Vec<u8>,
) {
    out.clear();
    out.reserve(4 + SNAPSHOT_HEADER_BYTES + slots.len() * SLOT_BYTES);
    let mut p = Put(out);
    p.bytes(&SNAPSHOT_MAGIC);
    put_header(&mut p, header);
    for s in slots {
        put_slot(&mut p, &s);
    }
}

/// Decodes a snapshot into `header` and `slots` (reused buffers).
pub fn decode_snapshot(
    bytes: &[u8],
    header: &mut SnapshotHeader,
    slots: &mut Vec<RobotSlot>,
) -> Result<(), DecodeError> {
    const WHAT: &str = "snapshot";
    check_magic(WHAT, bytes, SNAPSHOT_MAGIC)?;
    let body = &bytes[4..];
    if body.len() < SNAPSHOT_HEADER_BYTES {
        return Err(DecodeError::Length {
            what: WHAT,
            got: bytes.len(),
            want: 4 + SNAPSHOT_HEADER_BYTES,
        });
    }
    let mut t = Take(body);
    *header = take_header(&mut t);
    let n = header.capacity as usize;
    check_len(WHAT, t.0.len(), n.saturating_mul(SLOT_BYTES))?;
    slots.clear();
    slots.extend((0..n).map(|_| take_slot(&mut t)));
    Ok(())
}

/// Encodes a report message.
pub fn encode_report(r: &Report) -> [u8; REPORT_MESSAGE_BYTES] {
    let mut out = Vec::with_capacity(REPORT_MESSAGE_BYTES);
    let mut p = Put(&mut out);
    p.bytes(&REPORT_MAGIC);
    p.u32(r.protocol_version)
        .u32(r.kind)
        .u32(r.robot)
        .u32(r.pid);
    p.u64(r.tick).u64(r.incarnation).bytes(&r.scenario_hash);
    p.f64s(&r.pos).f64s(&r.vel).u32(r.flags).u32(r._reserved);
    let mut fixed = [0; REPORT_MESSAGE_BYTES];
    fixed.copy_from_slice(&out);
    fixed
}

/// Decodes a report message.
pub fn decode_report(bytes: &[u8]) -> Result<Report, DecodeError> {
    check_magic("report", bytes, REPORT_MAGIC)?;
    check_len("report", bytes.len(), REPORT_MESSAGE_BYTES)?;
    let mut t = Take(&bytes[4..]);
    Ok(Report {
        protocol_version: t.u32(),
        kind: t.u32(),
        robot: t.u32(),
        pid: t.u32(),
        tick: t.u64(),
        incarnation: t.u64(),
        scenario_hash: t.array(),
        pos: t.f64x2(),
        vel: t.f64x2(),
        flags: t.u32(),
        _reserved: t.u32(),
    })
}

/// An announcement as it travels: its header, the run id and the scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct AnnounceMessage {
    /// Protocol version, coordinator pid, wake mode, scenario hash, and the
    /// scenario's length.
    pub header: AnnounceHeader,
    /// The run id.
    pub run: String,
    /// The scenario in canonical JSON.
    pub scenario: String,
}

/// Encodes an announcement (`header.len` is set from the scenario).
pub fn encode_announce(m: &AnnounceMessage) -> Vec<u8> {
    let mut out = Vec::new();
    let h = &m.header;
    let mut p = Put(&mut out);
    p.bytes(&ANNOUNCE_MAGIC);
    p.u32(h.protocol_version)
        .u32(h.coordinator_pid)
        .u32(h.wake)
        .u32(h._reserved);
    p.bytes(&h.scenario_hash).u64(m.scenario.len() as u64);
    p.u32(m.run.len() as u32).bytes(m.run.as_bytes());
    p.bytes(m.scenario.as_bytes());
    out
}

/// Decodes an announcement.
pub fn decode_announce(bytes: &[u8]) -> Result<AnnounceMessage, DecodeError> {
    const WHAT: &str = "announcement";
    check_magic(WHAT, bytes, ANNOUNCE_MAGIC)?;
    let fixed = 4 + std::mem::size_of::<AnnounceHeader>() + 4;
    if bytes.len() < fixed {
        return Err(DecodeError::Length {
            what: WHAT,
            got: bytes.len(),
            want: fixed,
        });
    }
    let mut t = Take(&bytes[4..]);
    let header = AnnounceHeader {
        protocol_version: t.u32(),
        coordinator_pid: t.u32(),
        wake: t.u32(),
        _reserved: t.u32(),
        scenario_hash: t.array(),
        len: t.u64(),
    };
    let run_len = t.u32() as usize;
    let want = fixed
        .saturating_add(run_len)
        .saturating_add(header.len as usize);
    check_len(WHAT, bytes.len(), want)?;
    let (run, scenario) = t.0.split_at(run_len);
    let text = |b: &[u8]| String::from_utf8(b.to_vec()).map_err(|_| DecodeError::Utf8(WHAT));
    Ok(AnnounceMessage {
        header,
        run: text(run)?,
        scenario: text(scenario)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sealed_header_is_intact_until_any_field_changes() {
        let h = header().sealed();
        assert!(h.intact());
        assert_ne!(h.check, 0);
        let mut changed = [h; 5];
        changed[0].tick += 1;
        changed[1].va_pos[0] = f64::from_bits(h.va_pos[0].to_bits() ^ 1);
        changed[2].trail[7][1] += 1.0;
        changed[3].members ^= 1 << 31;
        changed[4].check ^= 1;
        assert!(changed.iter().all(|c| !c.intact()), "{changed:?}");
        // Across the byte-level encoding (another host) it stays intact.
        let mut out = Vec::new();
        encode_snapshot(&h, slots().into_iter(), &mut out);
        let (mut back, mut slots) = (SnapshotHeader::default(), Vec::new());
        decode_snapshot(&out, &mut back, &mut slots).unwrap();
        assert!(back.intact());
    }

    fn header() -> SnapshotHeader {
        SnapshotHeader {
            protocol_version: crate::PROTOCOL_VERSION,
            kind: 1,
            tick: 0x0102_0304_0506_0708,
            generation: 9,
            scenario_hash: std::array::from_fn(|i| i as u8),
            capacity: 2,
            members: 1,
            va_pos: [1.5, -0.0],
            va_vel: [f64::MIN_POSITIVE, 3.0e300],
            shape_axes: [1.5, 0.125],
            shape_heading: [-0.6, 0.8],
            deadline_ms: 2000,
            ordered: 1,
            trail: std::array::from_fn(|k| [k as f64, -(k as f64)]),
            trail_len: 3,
            check: 0,
        }
    }

    fn slots() -> Vec<RobotSlot> {
        vec![
            RobotSlot {
                id: 0,
                status: 1,
                incarnation: u64::MAX - 1,
                pos: [0.1, 0.2],
                vel: [-0.3, 0.4],
                order: 1,
                order_cell: [-5, 7],
                follow: 1,
            },
            RobotSlot::default(),
        ]
    }

    /// The bytes of a padding-free `repr(C)` value as it lies in memory.
    fn memory<T: Copy>(v: &T) -> Vec<u8> {
        let n = std::mem::size_of::<T>();
        // SAFETY: T is Copy with no padding (crate::wire asserts it), so
        // every byte of it is initialised; the slice lives within `v`.
        unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), n) }.to_vec()
    }

    #[test]
    fn a_snapshot_round_trips_bit_for_bit() {
        let mut bytes = Vec::new();
        encode_snapshot(&header(), slots().into_iter(), &mut bytes);
        assert_eq!(bytes.len(), 4 + SNAPSHOT_HEADER_BYTES + 2 * SLOT_BYTES);
        let (mut h, mut s) = (SnapshotHeader::default(), Vec::new());
        decode_snapshot(&bytes, &mut h, &mut s).expect("decodes");
        assert_eq!(h, header());
        assert_eq!(s, slots());
        assert_eq!(h.va_pos[1].to_bits(), (-0.0f64).to_bits());
    }

    #[test]
    fn the_layout_is_the_structs_memory_on_a_little_endian_host() {
        if cfg!(target_endian = "big") {
            return;
        }
        let mut bytes = Vec::new();
        encode_snapshot(&header(), slots().into_iter(), &mut bytes);
        let mut want = SNAPSHOT_MAGIC.to_vec();
        want.extend(memory(&header()));
        for s in slots() {
            want.extend(memory(&s));
        }
        assert_eq!(bytes, want);
        let r = Report {
            protocol_version: 2,
            kind: 2,
            robot: 3,
            pid: 4,
            tick: 5,
            incarnation: 6,
            scenario_hash: [7; 32],
            pos: [8.0, 9.0],
            vel: [10.0, 11.0],
            flags: 12,
            _reserved: 0,
        };
        assert_eq!(encode_report(&r)[4..], memory(&r)[..]);
        assert_eq!(decode_report(&encode_report(&r)), Ok(r));
    }

    #[test]
    fn an_announcement_round_trips() {
        let m = AnnounceMessage {
            header: AnnounceHeader {
                protocol_version: 2,
                coordinator_pid: 77,
                wake: 1,
                _reserved: 0,
                scenario_hash: [3; 32],
                len: 9,
            },
            run: "r-1".into(),
            scenario: "{\"a\":\"é\"}".into(),
        };
        let got = decode_announce(&encode_announce(&m)).expect("decodes");
        assert_eq!(got.run, m.run);
        assert_eq!(got.scenario, m.scenario);
        assert_eq!(got.header.len as usize, m.scenario.len());
    }

    #[test]
    fn malformed_messages_are_refused_with_what_is_wrong() {
        let mut bytes = Vec::new();
        encode_snapshot(&header(), slots().into_iter(), &mut bytes);
        let (mut h, mut s) = (SnapshotHeader::default(), Vec::new());
        let short = decode_snapshot(&bytes[..bytes.len() - 1], &mut h, &mut s);
        assert!(matches!(
            short,
            Err(DecodeError::Length {
                what: "snapshot",
                ..
            })
        ));
        let report = decode_snapshot(&encode_report(&Report::default()), &mut h, &mut s);
        assert!(matches!(report, Err(DecodeError::Magic { .. })));
        assert!(decode_report(&[]).is_err());
        assert!(decode_announce(b"FPFA").is_err());
    }
}
