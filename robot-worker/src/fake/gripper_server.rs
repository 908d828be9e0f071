//! The fake's Robotiq URCap socket: `GET <VAR>` → `<VAR> <n>`, `SET <VAR> <n> …` → `ack`,
//! byte for byte as the Robotiq Grippers URCap sends them: no newline (docs/ROBOT.md §6).
//! Finger motion and object contact are the world's ([`super::physics::Physics`]).

use std::net::TcpStream;
use std::sync::Arc;

use super::{Conn, Shared, serve_lines};

pub(super) fn serve(stream: TcpStream, shared: Arc<Shared>, conn: Conn) {
    // The URCap ends no reply with a newline: a client reads `ack` and `POS 3` as they are.
    let end = if shared.cfg.gripper_newline { "\n" } else { "" };
    serve_lines(stream, &shared, conn, None, end, |sh, line| {
        (answer(sh, line), false)
    });
}

fn answer(shared: &Shared, line: &str) -> String {
    let mut words = line.split_whitespace();
    let mut w = shared.world();
    match words.next() {
        Some("GET") => {
            let Some(var) = words.next() else {
                return "?".into();
            };
            let g = &w.gripper;
            let v: i64 = match var {
                "ACT" => g.act.into(),
                "STA" => g.sta.into(),
                "GTO" => g.gto.into(),
                "PRE" => g.pre.into(),
                "POS" => g.pos.round() as i64,
                "SPE" => g.spe.into(),
                "FOR" => g.force.into(),
                "OBJ" => g.obj.into(),
                "FLT" => g.flt.into(),
                _ => return "?".into(),
            };
            let v = if w.out_of_range { v + 300 } else { v };
            format!("{var} {v}")
        }
        Some("SET") => {
            let rest: Vec<&str> = words.collect();
            if rest.is_empty() || !rest.len().is_multiple_of(2) {
                return "?".into();
            }
            let mut pairs = Vec::new();
            for pair in rest.chunks(2) {
                let Ok(v) = pair[1].parse::<u8>() else {
                    return "?".into();
                };
                pairs.push((pair[0], v));
            }
            let now = w.time;
            let activation = shared.cfg.gripper_activation.as_secs_f64();
            let g = &mut w.gripper;
            for (var, v) in pairs {
                match var {
                    "ACT" if v == 0 => {
                        *g = super::GripperSim {
                            pos: g.pos,
                            ..Default::default()
                        };
                    }
                    "ACT" => {
                        g.act = 1;
                        if g.sta != 3 {
                            g.sta = 1;
                            g.active_at = Some(now + activation);
                        }
                    }
                    "GTO" => {
                        if g.act != 1 {
                            g.flt = 0x07;
                        } else {
                            g.gto = v.min(1);
                            // Closing further on a held object keeps it; anything else moves.
                            if !(g.holding && f64::from(g.pre) >= g.pos) {
                                g.holding = false;
                                g.obj = 0;
                            }
                        }
                    }
                    "POS" => g.pre = v,
                    "SPE" => g.spe = v,
                    "FOR" => g.force = v,
                    "ATR" | "ARD" => {}
                    _ => return "?".into(),
                }
            }
            "ack".into()
        }
        _ => "?".into(),
    }
}
