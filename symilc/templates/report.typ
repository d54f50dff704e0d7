// symilc report template. Everything it shows comes from data.json (written by symilc.report);
// results.json, the numbers behind the report, is attached to the PDF.
#let d = json("data.json")
#set document(title: d.title, author: "symilc", date: none)
#set page(paper: "a4", margin: (x: 2cm, y: 2.2cm), numbering: "1 / 1",
  header: context { if counter(page).get().first() > 1 [#set text(8pt, fill: luma(90)); symilc report: #d.model #h(1fr) #d.version] })
#set text(font: "Libertinus Serif", size: 10pt, lang: "en")
#show math.equation: set text(font: "New Computer Modern Math")
#set heading(numbering: "1.")
#show heading.where(level: 1): it => block(above: 1.4em, below: 0.8em, text(13pt, it))
#set par(justify: true)
#set table(stroke: (x, y) => if y == 0 { (bottom: 0.6pt) } else { (bottom: 0.2pt + luma(200)) }, inset: (x: 4pt, y: 3pt))
#pdf.attach("results.json", mime-type: "application/json", relationship: "data",
  description: "The numbers behind this report (symilc)")

#let m(s) = eval(s, mode: "math")
#let mk(s) = eval(s, mode: "markup")
#let say(p) = p.map(mk).join()   // a text item: pieces of markup, each evaluated on its own
#let notrun(s) = block(fill: luma(240), inset: 6pt, radius: 2pt, width: 100%, emph(s))
#let fig(f) = figure(image(f.file, width: f.at("width", default: 100%)), caption: eval(f.caption, mode: "markup"))
#let status-cell(s) = {
  let c = if s == "pass" { rgb("#1b7a2f") } else if s == "fail" { rgb("#b3261e") } else { rgb("#7a5c00") }
  text(fill: c, weight: "bold", s)
}

#align(center)[
  #text(17pt, weight: "bold")[symilc report: #d.model]
  #v(0.2em)
  #text(9pt)[Iterative learning control with an uncertain state delay (Wang & Wang, laws (5)–(6), condition (7)) · #d.version]
]
#v(0.6em)
#block(width: 100%, inset: 8pt, stroke: 0.4pt + luma(160), radius: 2pt, text(9.5pt)[
  *At a glance* \
  #for p in d.summary [#say(p) \ ]
])

= Plant and task
The plant (1) with state $x in RR^#d.plant.n$, input $u in RR^#d.plant.m$ and output $y in RR^#d.plant.r$:
$ dot(x)(t) = f(x(t), x(t - tau), t) + B(t) u(t) + w(x(t), t), quad y(t) = g(x(t), t) + v(t), $
#grid(columns: (1fr, 1fr), row-gutter: 1.1em, align: center + horizon,
  ..d.plant.equations.filter(e => not e.wide).map(e => $ #m(e.lhs) = #m(e.rhs) $))
#for e in d.plant.equations.filter(e => e.wide) [
  $ #m(e.lhs) = #m(e.rhs) $
]
#table(columns: (auto, 1fr), align: (left, left),
  table.header([*Task*], []),
  ..d.plant.task.map(r => (r.at(0), m(r.at(1)))).flatten())
#for note in d.plant.notes [#text(9pt, say(note)) \ ]

= Verdict
#if "missing" in d.verdict [
  #notrun(d.verdict.missing)
] else [
  *#mk(d.verdict.verdict)*
  #v(0.3em)
  // one unbreakable block per check, so that a check and its evidence stay on one page
  #let cols = (1.6fr, 0.9fr, 1.5fr, 0.6fr, 1.3fr)
  #let row(..cells) = grid(columns: cols, column-gutter: 6pt, align: (left, right, left, center, left), ..cells)
  #set text(8.5pt)
  #block(below: 3pt, row([*Check*], [*Value*], [*Threshold*], [*Status*], [*Where*]))
  #line(length: 100%, stroke: 0.6pt)
  #for r in d.verdict.rows {
    block(breakable: false, above: 0pt, below: 0pt, width: 100%, inset: (y: 3pt),
      stroke: (bottom: 0.2pt + luma(190)), stack(spacing: 2.5pt,
        row(mk(r.name), r.value, mk(r.threshold), status-cell(r.status), mk(r.where)),
        pad(left: 10pt, par(justify: false, text(7.5pt, fill: luma(70), mk(r.evidence))))))
  }
]

= The gain $L$
#if d.gain.math != none [
  $ #m(d.gain.lhs + " = " + d.gain.math) $
]
#for p in d.gain.paragraphs [#say(p) \ ]
#for f in d.gain.figures { fig(f) }

// the generic sections: a title, paragraphs, figures, then notes on what is not shown
#for s in d.sections [
  = #eval(s.title, mode: "markup")
  #for p in s.paragraphs [#say(p) \ ]
  #if "table" in s { table(columns: s.table.header.len(), ..s.table.header.map(h => strong(h)), ..s.table.rows.flatten().map(c => eval(c, mode: "markup"))) }
  #for f in s.figures { fig(f) }
  #for n in s.notes [#notrun(n)]
]

= What failed and why
#for s in d.findings [- #say(s)]
