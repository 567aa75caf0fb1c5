//! BLInK's screen: the demonstrations, the live joints with rate and jitter, the status,
//! the keys, and the learned path's preview.

use ratatui::Frame;
use ratatui::layout::{Constraint, Direction, Layout};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::canvas::{Canvas, Points};
use ratatui::widgets::{Block, Borders, List, ListItem, Paragraph};

use tactus_ipc::NUM_JOINTS;
use tactus_sim::NEUTRAL;

use super::app::{App, Preview};

impl App {
    pub(crate) fn render(&mut self, f: &mut Frame) {
        let rows = Layout::default()
            .direction(Direction::Vertical)
            .constraints([
                Constraint::Min(10),
                Constraint::Length(3),
                Constraint::Length(1),
            ])
            .split(f.area());
        let cols = Layout::default()
            .direction(Direction::Horizontal)
            .constraints([Constraint::Length(34), Constraint::Min(40)])
            .split(rows[0]);
        let items: Vec<ListItem> = self
            .demos
            .iter()
            .map(|p| {
                ListItem::new(
                    p.file_name()
                        .unwrap_or_default()
                        .to_string_lossy()
                        .into_owned(),
                )
            })
            .collect();
        let title = format!(" demonstrations ({}) ", self.demos.len());
        let list = List::new(items)
            .block(Block::default().borders(Borders::ALL).title(title))
            .highlight_style(Style::default().add_modifier(Modifier::REVERSED))
            .highlight_symbol("> ");
        f.render_stateful_widget(list, cols[0], &mut self.selected);
        if self.show_preview
            && let Some(p) = &self.preview
        {
            render_preview(f, cols[1], p);
        } else {
            self.render_live(f, cols[1]);
        }
        let mut status = vec![Span::raw(self.status.clone())];
        if let Some(b) = &self.busy {
            status = vec![Span::styled(b.clone(), Style::default().fg(Color::Yellow))];
        }
        if let Some(r) = &self.recording {
            status.insert(
                0,
                Span::styled(
                    format!("● REC {} samples  ", r.samples),
                    Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
                ),
            );
        }
        f.render_widget(
            Paragraph::new(Line::from(status))
                .block(Block::default().borders(Borders::ALL).title(" status ")),
            rows[1],
        );
        f.render_widget(
            Paragraph::new(
                "r record/stop  s stop  ↑↓ select  d delete  l learn  v preview  p replay  q quit",
            )
            .style(Style::default().fg(Color::DarkGray)),
            rows[2],
        );
    }

    pub(crate) fn render_live(&self, f: &mut Frame, area: ratatui::layout::Rect) {
        let mut lines = Vec::new();
        lines.push(Line::from(match self.rate.figures() {
            Some((rate, p50, p99, max)) => format!(
                "{rate:7.1} samples/s   interval p50 {p50:.3} ms  p99 {p99:.3} ms  max {max:.3} ms"
            ),
            None => "no samples yet".to_string(),
        }));
        if let Some(s) = &self.live {
            lines.push(Line::from(format!(
                "tick {}   grippers {:.0} % / {:.0} %",
                s.robot.tick, s.gripper[0], s.gripper[1]
            )));
            let names = tactus_ipc::joint_names();
            for j in 0..NUM_JOINTS {
                let (lo, hi) = (self.lower[j], self.upper[j]);
                let frac = ((s.position[j] - lo) / (hi - lo)).clamp(0.0, 1.0);
                let width = 24;
                let fill = (frac * width as f64).round() as usize;
                lines.push(Line::from(format!(
                    "{:<9} {:>7.3} rad [{}{}]",
                    names[j],
                    s.position[j],
                    "#".repeat(fill),
                    "-".repeat(width - fill)
                )));
            }
        } else {
            lines.push(Line::from(format!(
                "resting at neutral {:?}",
                NEUTRAL.map(|v| (v * 100.0).round() / 100.0)
            )));
        }
        f.render_widget(
            Paragraph::new(lines).block(
                Block::default()
                    .borders(Borders::ALL)
                    .title(" live joints "),
            ),
            area,
        );
    }
}

pub(crate) fn render_preview(f: &mut Frame, area: ratatui::layout::Rect, p: &Preview) {
    let all = p.demos.iter().flatten().chain(&p.learned);
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    let pad = 0.02;
    let demo_points: Vec<(f64, f64)> = p.demos.iter().flatten().copied().collect();
    let canvas = Canvas::default()
        .block(Block::default().borders(Borders::ALL).title(
            " preview: learned hand path (red) over the demonstrations (grey), top view x–y [m] ",
        ))
        .x_bounds([x0 - pad, x1 + pad])
        .y_bounds([y0 - pad, y1 + pad])
        .paint(|ctx| {
            ctx.draw(&Points {
                coords: &demo_points,
                color: Color::DarkGray,
            });
            ctx.layer();
            ctx.draw(&Points {
                coords: &p.learned,
                color: Color::Red,
            });
        });
    f.render_widget(canvas, area);
}
