//! Shared-memory message layouts exchanged between the coordinator and the robots.
//!
//! Every type here is `#[repr(C)]`, contains only plain numbers/arrays, has **no implicit
//! padding** (checked at compile time, see the `assert_no_padding!` invocations) and carries an
//! explicit iceoryx2 type name `fpf::v<PROTOCOL_VERSION>::<Type>` (`#[type_name(..)]`).
//! iceoryx2 only compares type name, size and alignment when a service is opened, so the
//! protocol version is part of the name: bump both together and a coordinator/robot version
//! mismatch fails at `open()` with `IncompatibleTypes` instead of misreading memory.
//!
//! Enumerations travel as plain `u32` fields; the matching Rust enums ([`SnapshotKind`],
//! [`SlotStatus`], [`ReportKind`]) convert with `from_u32` (returns `None` for unknown values,
//! never panics) and `as_u32` / `u32::from`.

use iceoryx2::prelude::ZeroCopySend;

/// Version of the wire protocol defined in this module. Bump on any layout or semantic change.
/// Every header/report carries it in its `protocol_version` field.
pub const PROTOCOL_VERSION: u32 = 7;

/// How many points of the virtual agent's trail (the route points it has
/// passed, newest last) a snapshot carries; equals `formation::agent::TRAIL_LEN`
/// (asserted where both are in scope, in the coordinator and the robot).
pub const TRAIL_LEN: usize = 8;

/// Length in bytes of the scenario hash (SHA-256) carried in headers and reports.
pub const SCENARIO_HASH_LEN: usize = 32;

/// Compile-time check that a `#[repr(C)]` struct has no implicit padding: its size must equal
/// the sum of its field sizes.
macro_rules! assert_no_padding {
    ($ty:ty { $($field:ident : $fty:ty),* $(,)? }) => {
        const _: () = {
            assert!(
                core::mem::size_of::<$ty>() == 0 $(+ core::mem::size_of::<$fty>())*,
                concat!(stringify!($ty), " has implicit padding")
            );
            // make sure the field list above is complete and correctly typed
            #[allow(dead_code)]
            fn __field_types(v: &$ty) { $(let _: &$fty = &v.$field;)* }
        };
    };
}

/// Kind of a snapshot (`SnapshotHeader::kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum SnapshotKind {
    /// A regular control tick: robots compute one step and report.
    Tick = 1,
    /// The run is over: robots send `Bye` and exit.
    Stop = 2,
}

impl SnapshotKind {
    /// Converts a raw wire value; `None` for unknown values.
    pub fn from_u32(v: u32) -> Option<Self> {
        match v {
            1 => Some(Self::Tick),
            2 => Some(Self::Stop),
            _ => None,
        }
    }

    /// The raw wire value.
    pub fn as_u32(self) -> u32 {
        self as u32
    }
}

impl From<SnapshotKind> for u32 {
    fn from(v: SnapshotKind) -> u32 {
        v.as_u32()
    }
}

/// Status of a robot slot in the snapshot (`RobotSlot::status`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum SlotStatus {
    /// No robot occupies this id.
    Vacant = 0,
    /// The robot with this id is a member of the formation.
    Member = 1,
}

impl SlotStatus {
    /// Converts a raw wire value; `None` for unknown values.
    pub fn from_u32(v: u32) -> Option<Self> {
        match v {
            0 => Some(Self::Vacant),
            1 => Some(Self::Member),
            _ => None,
        }
    }

    /// The raw wire value.
    pub fn as_u32(self) -> u32 {
        self as u32
    }
}

impl From<SlotStatus> for u32 {
    fn from(v: SlotStatus) -> u32 {
        v.as_u32()
    }
}

/// Kind of a robot report (`Report::kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum ReportKind {
    /// The robot process started and wants to join.
    Hello = 1,
    /// Result of one control step for `Report::tick`.
    Step = 2,
    /// The robot leaves (after `Stop` or on shutdown).
    Bye = 3,
}

impl ReportKind {
    /// Converts a raw wire value; `None` for unknown values.
    pub fn from_u32(v: u32) -> Option<Self> {
        match v {
            1 => Some(Self::Hello),
            2 => Some(Self::Step),
            3 => Some(Self::Bye),
            _ => None,
        }
    }

    /// The raw wire value.
    pub fn as_u32(self) -> u32 {
        self as u32
    }
}

impl From<ReportKind> for u32 {
    fn from(v: ReportKind) -> u32 {
        v.as_u32()
    }
}

/// User header of the snapshot service (`fpf/snapshot`). The payload is a `[RobotSlot]` slice
/// of length `capacity`, indexed by robot id.
///
/// Layout (272 bytes, align 8, no implicit padding): offsets 0 `protocol_version`, 4 `kind`,
/// 8 `tick`, 16 `generation`, 24 `scenario_hash`, 56 `capacity`, 60 `members`, 64 `va_pos`,
/// 80 `va_vel`, 96 `shape_axes`, 112 `shape_heading`, 128 `deadline_ms`, 132 `ordered`,
/// 136 `trail`, 264 `trail_len`, 268 `check`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("fpf::v7::SnapshotHeader")]
#[repr(C)]
pub struct SnapshotHeader {
    /// Must equal [`PROTOCOL_VERSION`].
    pub protocol_version: u32,
    /// [`SnapshotKind`] as `u32` (1 Tick, 2 Stop).
    pub kind: u32,
    /// Tick number this snapshot belongs to.
    pub tick: u64,
    /// Membership generation; changes whenever the member set changes.
    pub generation: u64,
    /// SHA-256 of the scenario TOML text.
    pub scenario_hash: [u8; SCENARIO_HASH_LEN],
    /// Number of slots in the payload slice (= max robot id + 1).
    pub capacity: u32,
    /// Number of slots with status `Member`.
    pub members: u32,
    /// Virtual agent position `[x, y]`.
    pub va_pos: [f64; 2],
    /// Virtual agent velocity `[vx, vy]`.
    pub va_vel: [f64; 2],
    /// The formation's shape in force: its semi-axes `[along, across]`
    /// its heading, as multiples of the ring's radius (`[1, 1]`: the
    /// paper's ring).
    pub shape_axes: [f64; 2],
    /// The shape's heading as a unit vector `[cos, sin]`.
    pub shape_heading: [f64; 2],
    /// Time budget for robots to report this tick, in milliseconds.
    pub deadline_ms: u32,
    /// How many slots carry a valid [`RobotSlot::order`] entry: `members`
    /// when the coordinator published the neighbour-grid order (scenarios
    /// with a robot-robot cut-off), else 0.
    pub ordered: u32,
    /// The virtual agent's trail `[x, y]`, oldest first; the first
    /// `trail_len` entries are valid. A robot that cannot see the agent
    /// heads for the newest one it can see.
    pub trail: [[f64; 2]; TRAIL_LEN],
    /// Valid entries of `trail` (at most [`TRAIL_LEN`]).
    pub trail_len: u32,
    /// [`crate::bytes::header_checksum`] of the other fields, set by
    /// [`SnapshotHeader::sealed`]: a robot refuses a header that does not
    /// match it ([`SnapshotHeader::intact`]). It catches accidental
    /// corruption only; whoever can write the snapshot can recompute it.
    pub check: u32,
}

assert_no_padding!(SnapshotHeader {
    protocol_version: u32,
    kind: u32,
    tick: u64,
    generation: u64,
    scenario_hash: [u8; SCENARIO_HASH_LEN],
    capacity: u32,
    members: u32,
    va_pos: [f64; 2],
    va_vel: [f64; 2],
    shape_axes: [f64; 2],
    shape_heading: [f64; 2],
    deadline_ms: u32,
    ordered: u32,
    trail: [[f64; 2]; TRAIL_LEN],
    trail_len: u32,
    check: u32,
});

impl SnapshotHeader {
    /// This header with its `check` set.
    pub fn sealed(mut self) -> Self {
        self.check = crate::bytes::header_checksum(&self);
        self
    }

    /// Whether `check` matches the other fields.
    pub fn intact(&self) -> bool {
        self.check == crate::bytes::header_checksum(self)
    }

    /// Decoded [`Self::kind`]; `None` for unknown values.
    pub fn snapshot_kind(&self) -> Option<SnapshotKind> {
        SnapshotKind::from_u32(self.kind)
    }
}

/// One element of the snapshot payload slice; index = robot id.
///
/// Layout (64 bytes, one cache line, align 64, no implicit padding): offsets 0 `id`,
/// 4 `status`, 8 `incarnation`, 16 `pos`, 32 `vel`, 48 `order`, 52 `order_cell`,
/// 60 `follow`. The alignment makes iceoryx2 place the payload on a line
/// boundary: at align 8 it would start 40 bytes into a line (after
/// iceoryx2's chunk header and the [`SnapshotHeader`]), and every slot a
/// robot reads (its own, each neighbour's, each step of the binary search
/// over the grid order) would be two cold cache lines instead of one.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("fpf::v7::RobotSlot")]
#[repr(C)]
#[repr(align(64))]
pub struct RobotSlot {
    /// Robot id (equals the slot index).
    pub id: u32,
    /// [`SlotStatus`] as `u32` (0 vacant, 1 member).
    pub status: u32,
    /// Incarnation of the robot process occupying the slot (changes on restart).
    pub incarnation: u64,
    /// Position `[x, y]`.
    pub pos: [f64; 2],
    /// Velocity `[vx, vy]`.
    pub vel: [f64; 2],
    /// For slot index `k < header.ordered`: the id of the member at rank
    /// `k` of the coordinator's neighbour grid (sorted by grid cell, then
    /// id), so a robot finds its neighbours by binary search instead of
    /// scanning every slot. Unrelated to this slot's own robot.
    pub order: u32,
    /// The grid cell `[x, y]` of the member at rank `k` (see `order`).
    pub order_cell: [i32; 2],
    /// 1: this slot's robot follows the virtual agent's trail even while
    /// it sees the agent (it has made no progress towards its place); 0:
    /// only when the agent is out of its sight.
    pub follow: u32,
}

assert_no_padding!(RobotSlot {
    id: u32,
    status: u32,
    incarnation: u64,
    pos: [f64; 2],
    vel: [f64; 2],
    order: u32,
    order_cell: [i32; 2],
    follow: u32,
});

impl RobotSlot {
    /// Decoded [`Self::status`]; `None` for unknown values.
    pub fn slot_status(&self) -> Option<SlotStatus> {
        SlotStatus::from_u32(self.status)
    }
}

/// Payload of a per-robot report service (`fpf/report/<id>`).
///
/// Layout (104 bytes, align 8, no implicit padding): offsets 0 `protocol_version`, 4 `kind`,
/// 8 `robot`, 12 `pid`, 16 `tick`, 24 `incarnation`, 32 `scenario_hash`, 64 `pos`, 80 `vel`,
/// 96 `flags`, 100 `_reserved`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("fpf::v7::Report")]
#[repr(C)]
pub struct Report {
    /// Must equal [`PROTOCOL_VERSION`].
    pub protocol_version: u32,
    /// [`ReportKind`] as `u32` (1 Hello, 2 Step, 3 Bye).
    pub kind: u32,
    /// Robot id of the sender.
    pub robot: u32,
    /// OS process id of the sender.
    pub pid: u32,
    /// Tick the report refers to (0 for Hello).
    pub tick: u64,
    /// Incarnation of the sending process.
    pub incarnation: u64,
    /// SHA-256 of the scenario TOML text the robot loaded.
    pub scenario_hash: [u8; SCENARIO_HASH_LEN],
    /// New position `[x, y]`.
    pub pos: [f64; 2],
    /// New velocity `[vx, vy]`.
    pub vel: [f64; 2],
    /// What the step did: `formation::dynamics::step_flags` bits (1 the
    /// safety filter acted, 2 its constraints contradicted, 4 the robot
    /// followed the trail).
    pub flags: u32,
    /// Zero.
    pub _reserved: u32,
}

assert_no_padding!(Report {
    protocol_version: u32,
    kind: u32,
    robot: u32,
    pid: u32,
    tick: u64,
    incarnation: u64,
    scenario_hash: [u8; SCENARIO_HASH_LEN],
    pos: [f64; 2],
    vel: [f64; 2],
    flags: u32,
    _reserved: u32,
});

impl Report {
    /// Decoded [`Self::kind`]; `None` for unknown values.
    pub fn report_kind(&self) -> Option<ReportKind> {
        ReportKind::from_u32(self.kind)
    }
}

/// User header of a robot process's report sample (`fpf/reports`). Each
/// robot process sends one report sample, its first report, and then
/// rewrites that sample's [`Report`] in place for every later one, under
/// the sequence lock whose word is [`ReportHeader::seq`]
/// ([`crate::seqlock`]); the coordinator holds the sample and reads it in
/// place.
///
/// `robot` and `pid` are written by the robot's transport, from the robot
/// id it holds the lock of and its own process id, whatever the report in
/// the payload claims: they say whose sample it is.
///
/// Layout (16 bytes, align 4, no implicit padding): offsets 0 `seq`,
/// 4 `robot`, 8 `pid`, 12 `_reserved`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("fpf::v7::ReportHeader")]
#[repr(C)]
pub struct ReportHeader {
    /// The sequence lock's word: odd while the report is rewritten,
    /// moved on by two per rewrite. Only accessed atomically once sent.
    pub seq: u32,
    /// Robot id of the sending process.
    pub robot: u32,
    /// OS process id of the sending process.
    pub pid: u32,
    /// Zero.
    pub _reserved: u32,
}

assert_no_padding!(ReportHeader {
    seq: u32,
    robot: u32,
    pid: u32,
    _reserved: u32,
});

impl ReportHeader {
    /// The sequence word of the header at `h`, for atomic access.
    ///
    /// # Safety
    /// `h` points to a live `ReportHeader` in shared memory, valid for the
    /// returned lifetime, whose `seq` is only accessed atomically.
    pub unsafe fn seq_word<'a>(h: *const ReportHeader) -> &'a std::sync::atomic::AtomicU32 {
        // SAFETY: per the caller; `AtomicU32` has the layout of `u32`, and
        // an atomic load from a read-only mapping is a plain load.
        unsafe { std::sync::atomic::AtomicU32::from_ptr(std::ptr::addr_of!((*h).seq) as *mut u32) }
    }
}

/// User header of the announce service (`fpf/announce`), whose payload is the scenario TOML
/// text as a `[u8]` slice of length `len`. The service keeps a history of 1 so late-joining
/// robots receive the current scenario.
///
/// Layout (56 bytes, align 8, no implicit padding): offsets 0 `protocol_version`, 4
/// `coordinator_pid`, 8 `wake`, 12 `_reserved`, 16 `scenario_hash`, 48 `len`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("fpf::v7::AnnounceHeader")]
#[repr(C)]
pub struct AnnounceHeader {
    /// Must equal [`PROTOCOL_VERSION`].
    pub protocol_version: u32,
    /// The coordinator's process id, so robots on the host can check that it
    /// lives in O(1) (`/proc/<pid>`) instead of listing every node.
    pub coordinator_pid: u32,
    /// How ticks are announced: a [`crate::wake::WakeMode`] as `u32`
    /// (1: iceoryx2 events, 2: the futex page).
    pub wake: u32,
    /// Zero.
    pub _reserved: u32,
    /// SHA-256 of the scenario text in the payload.
    pub scenario_hash: [u8; SCENARIO_HASH_LEN],
    /// Length of the TOML text in bytes (= payload slice length).
    pub len: u64,
}

assert_no_padding!(AnnounceHeader {
    protocol_version: u32,
    coordinator_pid: u32,
    wake: u32,
    _reserved: u32,
    scenario_hash: [u8; SCENARIO_HASH_LEN],
    len: u64,
});

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{align_of, offset_of, size_of};

    #[test]
    fn layouts() {
        assert_eq!(size_of::<SnapshotHeader>(), 272);
        assert_eq!(offset_of!(SnapshotHeader, trail), 136);
        assert_eq!(offset_of!(SnapshotHeader, trail_len), 264);
        assert_eq!(offset_of!(SnapshotHeader, shape_axes), 96);
        assert_eq!(offset_of!(Report, flags), 96);
        assert_eq!(align_of::<SnapshotHeader>(), 8);
        assert_eq!(offset_of!(SnapshotHeader, va_pos), 64);
        assert_eq!(offset_of!(SnapshotHeader, ordered), 132);
        assert_eq!(size_of::<RobotSlot>(), 64);
        assert_eq!(align_of::<RobotSlot>(), 64);
        assert_eq!(offset_of!(RobotSlot, order_cell), 52);
        assert_eq!(offset_of!(RobotSlot, order), 48);
        assert_eq!(offset_of!(RobotSlot, vel), 32);
        assert_eq!(size_of::<Report>(), 104);
        assert_eq!(offset_of!(Report, pos), 64);
        assert_eq!(size_of::<AnnounceHeader>(), 56);
        assert_eq!(offset_of!(AnnounceHeader, len), 48);
        assert_eq!(offset_of!(AnnounceHeader, wake), 8);
        assert_eq!(offset_of!(AnnounceHeader, coordinator_pid), 4);
    }

    #[test]
    fn enum_round_trip() {
        for k in [SnapshotKind::Tick, SnapshotKind::Stop] {
            assert_eq!(SnapshotKind::from_u32(k.as_u32()), Some(k));
        }
        for k in [SlotStatus::Vacant, SlotStatus::Member] {
            assert_eq!(SlotStatus::from_u32(u32::from(k)), Some(k));
        }
        for k in [ReportKind::Hello, ReportKind::Step, ReportKind::Bye] {
            assert_eq!(ReportKind::from_u32(k.as_u32()), Some(k));
        }
        assert_eq!(SnapshotKind::from_u32(0), None);
        assert_eq!(SlotStatus::from_u32(2), None);
        assert_eq!(ReportKind::from_u32(u32::MAX), None);
    }

    #[test]
    fn type_names_carry_protocol_version() {
        let v = format!("fpf::v{PROTOCOL_VERSION}::");
        use iceoryx2::prelude::ZeroCopySend;
        // SAFETY: only reads the static type name string.
        unsafe {
            assert_eq!(
                <SnapshotHeader as ZeroCopySend>::type_name(),
                "fpf::v7::SnapshotHeader"
            );
            assert!(<SnapshotHeader as ZeroCopySend>::type_name().starts_with(&v));
            assert_eq!(
                <RobotSlot as ZeroCopySend>::type_name(),
                "fpf::v7::RobotSlot"
            );
            assert_eq!(<Report as ZeroCopySend>::type_name(), "fpf::v7::Report");
            assert_eq!(
                <AnnounceHeader as ZeroCopySend>::type_name(),
                "fpf::v7::AnnounceHeader"
            );
        }
    }
}
