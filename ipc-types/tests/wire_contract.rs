//! The wire contract: the layout of every shared-memory type is pinned per
//! [`PROTOCOL_VERSION`], so a layout change without a version bump fails
//! here instead of letting mismatched binaries misread each other's memory.

use core::mem::{align_of, offset_of, size_of, size_of_val};
use iceoryx2::prelude::ZeroCopySend;
use ipc_types::{
    AnnounceHeader, Report, ReportHeader, RobotSlot, SnapshotHeader, PROTOCOL_VERSION,
};

/// The layout of one wire type: fields are `(name, offset, size)` in
/// declaration order.
#[derive(Debug, PartialEq)]
struct Layout {
    name: &'static str,
    size: usize,
    align: usize,
    fields: Vec<(&'static str, usize, usize)>,
}

/// The pinned layout of one wire type (as [`Layout`], but `const`).
struct Pinned {
    name: &'static str,
    size: usize,
    align: usize,
    fields: &'static [(&'static str, usize, usize)],
}

impl Pinned {
    fn layout(&self) -> Layout {
        Layout {
            name: self.name,
            size: self.size,
            align: self.align,
            fields: self.fields.to_vec(),
        }
    }
}

/// Every protocol version's layouts. A new version adds an entry; old
/// entries stay as the record of what each version meant.
const PINNED: &[(u32, &[Pinned])] = &[
    (2, &[HEADER_V2, SLOT_V2, REPORT_V2, ANNOUNCE_V2]),
    // 3: the header's last word is the checksum `check` (was `_reserved`).
    (3, &[HEADER_V3, SLOT_V2, REPORT_V2, ANNOUNCE_V2]),
    // 4: the same layouts; with the futex page the snapshot is one sample
    // rewritten in place under the page's sequence lock (ipc-types/src/wake.rs).
    (4, &[HEADER_V3, SLOT_V2, REPORT_V2, ANNOUNCE_V2]),
    // 5: reports travel in one sample per robot process, rewritten in place
    // under the sequence lock in its new user header.
    (
        5,
        &[HEADER_V3, SLOT_V2, REPORT_V2, REPORT_HEADER_V5, ANNOUNCE_V2],
    ),
    // 6: a slot is aligned to its cache line, so the snapshot's payload
    // starts on one.
    (
        6,
        &[HEADER_V3, SLOT_V6, REPORT_V2, REPORT_HEADER_V5, ANNOUNCE_V2],
    ),
    // 7: the header carries the formation's shape in force (axes and
    // heading) after the virtual agent's state.
    (
        7,
        &[HEADER_V7, SLOT_V6, REPORT_V2, REPORT_HEADER_V5, ANNOUNCE_V2],
    ),
];

const HEADER_V7: Pinned = Pinned {
    name: "SnapshotHeader",
    size: 272,
    align: 8,
    fields: &[
        ("protocol_version", 0, 4),
        ("kind", 4, 4),
        ("tick", 8, 8),
        ("generation", 16, 8),
        ("scenario_hash", 24, 32),
        ("capacity", 56, 4),
        ("members", 60, 4),
        ("va_pos", 64, 16),
        ("va_vel", 80, 16),
        ("shape_axes", 96, 16),
        ("shape_heading", 112, 16),
        ("deadline_ms", 128, 4),
        ("ordered", 132, 4),
        ("trail", 136, 128),
        ("trail_len", 264, 4),
        ("check", 268, 4),
    ],
};

const SLOT_V6: Pinned = Pinned {
    align: 64,
    ..SLOT_V2
};

const REPORT_HEADER_V5: Pinned = Pinned {
    name: "ReportHeader",
    size: 16,
    align: 4,
    fields: &[
        ("seq", 0, 4),
        ("robot", 4, 4),
        ("pid", 8, 4),
        ("_reserved", 12, 4),
    ],
};

const HEADER_V2: Pinned = Pinned {
    name: "SnapshotHeader",
    size: 240,
    align: 8,
    fields: &[
        ("protocol_version", 0, 4),
        ("kind", 4, 4),
        ("tick", 8, 8),
        ("generation", 16, 8),
        ("scenario_hash", 24, 32),
        ("capacity", 56, 4),
        ("members", 60, 4),
        ("va_pos", 64, 16),
        ("va_vel", 80, 16),
        ("deadline_ms", 96, 4),
        ("ordered", 100, 4),
        ("trail", 104, 128),
        ("trail_len", 232, 4),
        ("_reserved", 236, 4),
    ],
};

const HEADER_V3: Pinned = Pinned {
    name: "SnapshotHeader",
    size: 240,
    align: 8,
    fields: &[
        ("protocol_version", 0, 4),
        ("kind", 4, 4),
        ("tick", 8, 8),
        ("generation", 16, 8),
        ("scenario_hash", 24, 32),
        ("capacity", 56, 4),
        ("members", 60, 4),
        ("va_pos", 64, 16),
        ("va_vel", 80, 16),
        ("deadline_ms", 96, 4),
        ("ordered", 100, 4),
        ("trail", 104, 128),
        ("trail_len", 232, 4),
        ("check", 236, 4),
    ],
};

const SLOT_V2: Pinned = Pinned {
    name: "RobotSlot",
    size: 64,
    align: 8,
    fields: &[
        ("id", 0, 4),
        ("status", 4, 4),
        ("incarnation", 8, 8),
        ("pos", 16, 16),
        ("vel", 32, 16),
        ("order", 48, 4),
        ("order_cell", 52, 8),
        ("follow", 60, 4),
    ],
};

const REPORT_V2: Pinned = Pinned {
    name: "Report",
    size: 104,
    align: 8,
    fields: &[
        ("protocol_version", 0, 4),
        ("kind", 4, 4),
        ("robot", 8, 4),
        ("pid", 12, 4),
        ("tick", 16, 8),
        ("incarnation", 24, 8),
        ("scenario_hash", 32, 32),
        ("pos", 64, 16),
        ("vel", 80, 16),
        ("flags", 96, 4),
        ("_reserved", 100, 4),
    ],
};

const ANNOUNCE_V2: Pinned = Pinned {
    name: "AnnounceHeader",
    size: 56,
    align: 8,
    fields: &[
        ("protocol_version", 0, 4),
        ("coordinator_pid", 4, 4),
        ("wake", 8, 4),
        ("_reserved", 12, 4),
        ("scenario_hash", 16, 32),
        ("len", 48, 8),
    ],
};

/// The measured layout of `$ty`, whose fields must all be listed: the
/// destructuring without `..` stops compiling when a field is added.
macro_rules! layout {
    ($ty:ident { $($field:ident),+ $(,)? }) => {{
        let v = $ty::default();
        // A compile error here ("pattern requires `..`") means the type has
        // a field this list lacks: add it, then the layout test tells the rest.
        let $ty { $($field: _),+ } = v;
        Layout {
            name: stringify!($ty),
            size: size_of::<$ty>(),
            align: align_of::<$ty>(),
            fields: vec![$((stringify!($field), offset_of!($ty, $field), size_of_val(&v.$field))),+],
        }
    }};
}

/// The layouts of this build's wire types, in the order of [`PINNED`].
fn measured() -> Vec<Layout> {
    vec![
        layout!(SnapshotHeader {
            protocol_version,
            kind,
            tick,
            generation,
            scenario_hash,
            capacity,
            members,
            va_pos,
            va_vel,
            shape_axes,
            shape_heading,
            deadline_ms,
            ordered,
            trail,
            trail_len,
            check,
        }),
        layout!(RobotSlot {
            id,
            status,
            incarnation,
            pos,
            vel,
            order,
            order_cell,
            follow,
        }),
        layout!(Report {
            protocol_version,
            kind,
            robot,
            pid,
            tick,
            incarnation,
            scenario_hash,
            pos,
            vel,
            flags,
            _reserved,
        }),
        layout!(ReportHeader {
            seq,
            robot,
            pid,
            _reserved,
        }),
        layout!(AnnounceHeader {
            protocol_version,
            coordinator_pid,
            wake,
            _reserved,
            scenario_hash,
            len,
        }),
    ]
}

/// The pinned layouts of `version`, if pinned.
fn pinned(version: u32) -> Option<Vec<Layout>> {
    PINNED
        .iter()
        .find(|(v, _)| *v == version)
        .map(|(_, types)| types.iter().map(Pinned::layout).collect())
}

#[test]
fn layout_matches_the_one_pinned_for_protocol_version() {
    let now = measured();
    let Some(pinned) = pinned(PROTOCOL_VERSION) else {
        panic!(
            "PROTOCOL_VERSION {PROTOCOL_VERSION} has no pinned layout: pin its layout in \
             PINNED in ipc-types/tests/wire_contract.rs; measured:\n{now:#?}"
        );
    };
    for (n, p) in now.iter().zip(&pinned) {
        assert_eq!(
            n, p,
            "the layout of {} changed: bump PROTOCOL_VERSION in ipc-types/src/wire.rs and pin \
             the new layout here (ipc-types/tests/wire_contract.rs); left is measured",
            n.name
        );
    }
    assert_eq!(
        now.len(),
        pinned.len(),
        "a wire type is missing from PINNED or measured()"
    );
}

#[test]
fn every_pinned_version_is_listed_once() {
    for (i, (v, _)) in PINNED.iter().enumerate() {
        assert!(
            PINNED[..i].iter().all(|(w, _)| w != v),
            "protocol version {v} is pinned twice"
        );
    }
}

/// iceoryx2 compares type names when a service opens, so the version in
/// the name is what turns a mismatch into `IncompatibleTypes`.
#[test]
fn type_names_carry_protocol_version() {
    // SAFETY: `type_name` only returns the static name set by `#[type_name]`.
    let names = unsafe {
        [
            <SnapshotHeader as ZeroCopySend>::type_name(),
            <RobotSlot as ZeroCopySend>::type_name(),
            <Report as ZeroCopySend>::type_name(),
            <ReportHeader as ZeroCopySend>::type_name(),
            <AnnounceHeader as ZeroCopySend>::type_name(),
        ]
    };
    for (name, layout) in names.iter().zip(measured()) {
        assert_eq!(
            *name,
            format!("fpf::v{PROTOCOL_VERSION}::{}", layout.name),
            "the #[type_name] of {} must carry PROTOCOL_VERSION (ipc-types/src/wire.rs)",
            layout.name
        );
    }
}
